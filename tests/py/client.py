"""A gRPC client of maca.v1.Learner written only from proto/ (stubs by grpc_tools.protoc).

Usage: PYTHONPATH=<generated stubs> python3 client.py HOST:PORT

Reads the training status, then sends bytes that are no ExperienceChunk and a well-formed
chunk from a worker that never registered; the learner must refuse both with INVALID_ARGUMENT.
"""

import sys

import grpc

from maca.v1 import learner_pb2, learner_pb2_grpc


def main() -> int:
    target = sys.argv[1]
    with grpc.insecure_channel(target) as channel:
        stub = learner_pb2_grpc.LearnerStub(channel)
        status = stub.GetStatus(learner_pb2.StatusRequest(), timeout=5)
        print(f"scenario={status.scenario} algo={status.algo} state={status.state}")

        # Raw bytes through the PushExperience method: not a protobuf ExperienceChunk.
        raw = channel.stream_unary(
            "/maca.v1.Learner/PushExperience",
            request_serializer=lambda b: b,
            response_deserializer=learner_pb2.PushSummary.FromString,
        )
        try:
            raw(iter([b"\xff\xff\xff\xff garbage \x00\x01"]), timeout=5)
            print("garbage: accepted")
        except grpc.RpcError as e:
            print(f"garbage: {e.code().name}: {e.details()}")

        chunk = learner_pb2.ExperienceChunk(
            worker_id=424242, envs=1, steps=1, n_uavs=3, obs_dim=38,
            obs=bytes(2 * 3 * 38 * 4), actions=bytes(3 * 4), eas=bytes(3),
            rewards=bytes(4), done=bytes(1),
        )
        try:
            stub.PushExperience(iter([chunk]), timeout=5)
            print("unknown worker: accepted")
        except grpc.RpcError as e:
            print(f"unknown worker: {e.code().name}: {e.details()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
