# The MACA swarm trainer image, built without any base image (no registry can be reached):
# docker/build-image.sh copies our three binaries and exactly the shared libraries they link
# (from `ldd`) into docker/context/rootfs, and this file puts that tree into an empty image.
FROM scratch
COPY rootfs/ /
ENV PATH=/usr/local/bin \
    RUST_LOG=info \
    MACA_LISTEN=0.0.0.0:50051
# The learner's gRPC port.
EXPOSE 50051
CMD ["learner"]
