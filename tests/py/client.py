"""A gRPC client of maca.v1.Learner written only from proto/ (stubs by grpc_tools.protoc from
proto/maca/v1/learner.proto, as top-level modules learner_pb2 and learner_pb2_grpc).

Usage: PYTHONPATH=<generated stubs> python3 client.py HOST:PORT --protocol N
       [--token TOKEN_FILE] [--ca CA_PEM]

Reads the training status (first without credentials, then with the token if one is given),
registers, then sends bytes that are no ExperienceChunk, a chunk tagged with another worker's
id, and a chunk without the worker key. Prints one line per call: `what: CODE[: details]`.
"""

import argparse
import sys

import grpc

import learner_pb2
import learner_pb2_grpc


def outcome(call) -> str:
    try:
        call()
        return "OK"
    except grpc.RpcError as e:
        return f"{e.code().name}: {e.details()}"


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("target")
    p.add_argument("--protocol", type=int, required=True)
    p.add_argument("--token")
    p.add_argument("--ca")
    a = p.parse_args()
    if a.ca:
        with open(a.ca, "rb") as f:
            creds = grpc.ssl_channel_credentials(root_certificates=f.read())
        # The learner's certificate names localhost (and 127.0.0.1); check it by name.
        channel = grpc.secure_channel(
            a.target, creds, options=(("grpc.ssl_target_name_override", "localhost"),))
    else:
        channel = grpc.insecure_channel(a.target)
    md = []
    if a.token:
        with open(a.token) as f:
            md = [("authorization", "Bearer " + f.read().strip())]
    with channel:
        stub = learner_pb2_grpc.LearnerStub(channel)
        print("status without token:", outcome(
            lambda: stub.GetStatus(learner_pb2.StatusRequest(), timeout=5)))
        status = stub.GetStatus(learner_pb2.StatusRequest(), timeout=5, metadata=md)
        print(f"scenario={status.scenario} algo={status.algo} state={status.state}")
        cfg = stub.Register(
            learner_pb2.WorkerHello(host="python", envs=1, transport="grpc",
                                    protocol=a.protocol),
            timeout=5, metadata=md)
        keyed = md + [("x-maca-worker-key", cfg.worker_key)]

        # Raw bytes through the PushExperience method: not a protobuf ExperienceChunk.
        raw = channel.stream_unary(
            "/maca.v1.Learner/PushExperience",
            request_serializer=lambda b: b,
            response_deserializer=learner_pb2.PushSummary.FromString,
        )
        print("garbage:", outcome(
            lambda: raw(iter([b"\xff\xff\xff\xff garbage \x00\x01"]), timeout=5,
                        metadata=keyed)))

        def chunk(worker_id):
            return learner_pb2.ExperienceChunk(
                worker_id=worker_id, envs=1, steps=1, n_uavs=3, obs_dim=38,
                obs=bytes(2 * 3 * 38 * 4), actions=bytes(3 * 4), eas=bytes(3),
                rewards=bytes(4), done=bytes(1),
            )

        print("other worker:", outcome(
            lambda: stub.PushExperience(iter([chunk(424242)]), timeout=5, metadata=keyed)))
        print("no key:", outcome(
            lambda: stub.PushExperience(iter([chunk(cfg.worker_id)]), timeout=5, metadata=md)))
        print("own chunk:", outcome(
            lambda: stub.PushExperience(iter([chunk(cfg.worker_id)]), timeout=5,
                                        metadata=keyed)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
