#!/usr/bin/env bash
# Builds the image maca-swarm:local (or $MACA_IMAGE) from this workspace's binaries, with no base
# image.
#
#   docker/build-image.sh [debug|release]     (default: release)
#
# The binaries are built (cargo build --bins), then copied with every shared library `ldd`
# lists, the dynamic loader, and an empty /tmp (iceoryx2 keeps node records there) into
# docker/context/rootfs; `docker build` turns that tree into an image FROM scratch.
set -euo pipefail
cd "$(dirname "$0")/.."
profile="${1:-release}"
case "$profile" in
  release) cargo build --release --locked --bins; dir=target/release ;;
  debug) cargo build --locked --bins; dir=target/debug ;;
  *) echo "usage: $0 [debug|release]" >&2; exit 2 ;;
esac
image="${MACA_IMAGE:-maca-swarm:local}"
ctx=docker/context
rm -rf "$ctx"
mkdir -p "$ctx/rootfs/usr/local/bin" "$ctx/rootfs/tmp" "$ctx/rootfs/runs" "$ctx/rootfs/etc"
chmod 1777 "$ctx/rootfs/tmp"
for b in learner rollout-worker maca; do
  cp "$dir/$b" "$ctx/rootfs/usr/local/bin/"
  # Every library the binary links, at the same absolute path inside the image.
  ldd "$dir/$b" | awk '/=>/ {print $3} /^[ \t]*\// {print $1}' | while read -r lib; do
    [ -e "$lib" ] || continue
    mkdir -p "$ctx/rootfs$(dirname "$lib")"
    cp -L "$lib" "$ctx/rootfs$lib"
  done
done
echo "root:x:0:0:root:/:/usr/local/bin/maca" > "$ctx/rootfs/etc/passwd"
cp docker/Dockerfile "$ctx/Dockerfile"
docker build -q -t "$image" "$ctx"
echo "built $image from $dir"
