"""A stand-in for the ``hec`` binary, enough for ``hec-gym train`` to run without a Rust build:
``config`` appends acting settings to the file it is given, ``health`` checks that the port
accepts connections, ``memory-server`` acknowledges every pushed chunk, ``learner`` serves a
parameter stream that never sends anything (the actors act at random: learning never starts).
It learns nothing; the tests with the real binary (HEC_BIN) check the learning."""

import socket
import sys
import threading
from concurrent import futures

import grpc

from hec_gym.proto import hec_pb2 as pb
from hec_gym.proto import hec_pb2_grpc as pb_grpc

ACTING = """
[algo]
name = "optionem"
options = 2
hidden = [8]
layer_norm = false
option_epsilon = 0.1
temperature = 1.0
exploration_noise = 0.1

[train]
learning_starts = 1000000000
chunk_len = 16
"""


def flag(args, name):
    return args[args.index(name) + 1]


class Memory(pb_grpc.MemoryServicer):
    def __init__(self):
        self.lock = threading.Lock()
        self.size = 0

    def Push(self, request_iterator, context):
        for c in request_iterator:
            with self.lock:
                self.size += len(c.rewards) // 4
                size = self.size
            yield pb.PushAck(trajectory=c.trajectory, stored=len(c.rewards) // 4, size=size)


class Params(pb_grpc.ParamsServicer):
    def Subscribe(self, request, context):
        while context.is_active():
            threading.Event().wait(0.2)
        return
        yield


def serve(listen, add):
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=8))
    add(server)
    server.add_insecure_port(listen)
    server.start()
    server.wait_for_termination()
    return 0


def main(argv):
    command, args = argv[0], argv[1:]
    if command == "config":
        with open(flag(args, "--config"), encoding="utf-8") as f:
            sys.stdout.write(f.read() + ACTING)
        return 0
    if command == "health":
        addr = flag(args, "--addr").split("://", 1)[-1]
        host, port = addr.rsplit(":", 1)
        try:
            socket.create_connection((host, int(port)), timeout=1).close()
        except OSError:
            return 1
        return 0
    if command == "memory-server":
        return serve(flag(args, "--listen"), lambda s: pb_grpc.add_MemoryServicer_to_server(Memory(), s))
    if command == "learner":
        return serve(flag(args, "--listen"), lambda s: pb_grpc.add_ParamsServicer_to_server(Params(), s))
    print(f"fake hec: no command {command}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
