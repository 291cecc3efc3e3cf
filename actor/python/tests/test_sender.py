"""ChunkSender against an in-process gRPC Memory that drops the stream and refuses chunks:
every chunk is stored exactly once and in order, a refused one is dropped and counted, and the
window holds the actor back while acknowledgements are late."""

import threading
import time
from concurrent import futures

import grpc

from hec_gym.client import ChunkSender, ParamsSubscriber
from hec_gym.proto import hec_pb2 as pb
from hec_gym.proto import hec_pb2_grpc as pb_grpc


class FlakyMemory(pb_grpc.MemoryServicer):
    def __init__(self, break_after=(), refuse=(), delay=0.0):
        self.stored = []
        self.lock = threading.Lock()
        self.break_after = list(break_after)  # stream breaks after this many stored chunks
        self.refuse = set(refuse)  # trajectory ids refused with INVALID_ARGUMENT
        self.delay = delay
        self.streams = 0

    def Push(self, request_iterator, context):
        with self.lock:
            self.streams += 1
        for chunk in request_iterator:
            if chunk.trajectory in self.refuse:
                context.abort(grpc.StatusCode.INVALID_ARGUMENT, "bad chunk")
            time.sleep(self.delay)
            with self.lock:
                self.stored.append(chunk.trajectory)
                n = len(self.stored)
                broken = bool(self.break_after) and n == self.break_after[0]
                if broken:
                    self.break_after.pop(0)
            yield pb.PushAck(trajectory=chunk.trajectory, stored=1, size=n)
            if broken:
                context.abort(grpc.StatusCode.UNAVAILABLE, "going away")


def serve(servicer):
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
    pb_grpc.add_MemoryServicer_to_server(servicer, server)
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    return server, f"127.0.0.1:{port}"


def test_broken_streams_lose_and_duplicate_nothing():
    mem = FlakyMemory(break_after=[3, 7, 8])
    server, addr = serve(mem)
    try:
        s = ChunkSender(addr, window=2)
        for i in range(20):
            s.push(pb.Chunk(trajectory=i))
        assert s.close(timeout=30)
        assert mem.stored == list(range(20))
        assert s.acked == 20 and s.rejected == 0 and s.reconnects == 3
    finally:
        server.stop(0)


def test_a_refused_chunk_is_dropped_and_the_rest_arrive():
    mem = FlakyMemory(refuse={5})
    server, addr = serve(mem)
    try:
        s = ChunkSender(addr, window=4)
        for i in range(10):
            s.push(pb.Chunk(trajectory=i))
        assert s.close(timeout=30)
        assert mem.stored == [i for i in range(10) if i != 5]
        assert s.rejected == 1
    finally:
        server.stop(0)


def test_the_window_holds_the_actor_back():
    mem = FlakyMemory(delay=0.2)
    server, addr = serve(mem)
    try:
        s = ChunkSender(addr, window=1)
        t = time.monotonic()
        for i in range(4):
            s.push(pb.Chunk(trajectory=i))
        # The fourth push waits for the third acknowledgement: at least 3 x 0.2 s.
        assert time.monotonic() - t >= 0.55
        assert s.close(timeout=30)
        assert mem.stored == [0, 1, 2, 3]
    finally:
        server.stop(0)


def test_no_server_yet_then_one_arrives():
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    s = ChunkSender(f"127.0.0.1:{port}", window=2)
    s.push(pb.Chunk(trajectory=1))
    time.sleep(0.5)
    mem = FlakyMemory()
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
    pb_grpc.add_MemoryServicer_to_server(mem, server)
    server.add_insecure_port(f"127.0.0.1:{port}")
    server.start()
    try:
        s.push(pb.Chunk(trajectory=2))
        assert s.close(timeout=30)
        assert mem.stored == [1, 2]
    finally:
        server.stop(0)


def test_unauthenticated_stops_pushing_with_the_reason():
    class Locked(pb_grpc.MemoryServicer):
        def Push(self, request_iterator, context):
            context.abort(grpc.StatusCode.UNAUTHENTICATED, "missing token")

    server, addr = serve(Locked())
    try:
        s = ChunkSender(addr)
        s.push(pb.Chunk(trajectory=1))
        s.close(timeout=5)
        assert s.fatal and "UNAUTHENTICATED" in s.fatal
        try:
            s.push(pb.Chunk(trajectory=2))
            raise AssertionError("push after a fatal error must raise")
        except RuntimeError as e:
            assert "missing token" in str(e)
    finally:
        server.stop(0)


def test_params_subscriber_keeps_the_newest_and_skips_empty_placeholders():
    class Params(pb_grpc.ParamsServicer):
        def Subscribe(self, request, context):
            yield pb.ParamSet(version=0)  # the placeholder with no nets
            for v in (1, 2, 3):
                yield pb.ParamSet(version=v, nets=[pb.NamedParams(name="policy", params=b"\x00\x00\x80\x3f" * 2)])
            time.sleep(5)

    server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
    pb_grpc.add_ParamsServicer_to_server(Params(), server)
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    try:
        sub = ParamsSubscriber(f"127.0.0.1:{port}")
        assert sub.wait(10)
        deadline = time.monotonic() + 10
        while sub.poll(-1)[0] < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        version, nets = sub.poll(-1)
        assert version == 3 and nets["policy"].tolist() == [1.0, 1.0]
        assert sub.poll(3) is None
        sub.stop()
    finally:
        server.stop(0)
