"""The clients over TLS (``--tls-ca``), against an in-process server with the repository's
test certificates (memory-server/tests/certs: a CA and a localhost / 127.0.0.1 certificate)."""

import os
from concurrent import futures

import grpc
import pytest

from hec_gym.client import ChunkSender, MemoryClient, Tls, target
from hec_gym.proto import hec_pb2 as pb
from hec_gym.proto import hec_pb2_grpc as pb_grpc

CERTS = os.path.join(os.path.dirname(__file__), "..", "..", "..", "memory-server", "tests", "certs")


class Memory(pb_grpc.MemoryServicer):
    def __init__(self):
        self.stored = []

    def Push(self, request_iterator, context):
        for c in request_iterator:
            self.stored.append(c.trajectory)
            yield pb.PushAck(trajectory=c.trajectory, stored=1, size=len(self.stored))

    def Stats(self, request, context):
        return pb.StatsReply(size=len(self.stored), capacity=10)


def read(name):
    with open(os.path.join(CERTS, name), "rb") as f:
        return f.read()


@pytest.fixture()
def tls_server():
    mem = Memory()
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
    pb_grpc.add_MemoryServicer_to_server(mem, server)
    creds = grpc.ssl_server_credentials([(read("server.key"), read("server.pem"))])
    port = server.add_secure_port("127.0.0.1:0", creds)
    server.start()
    yield mem, port
    server.stop(0)


def test_push_and_query_over_tls(tls_server):
    mem, port = tls_server
    tls = Tls.from_files(os.path.join(CERTS, "ca.pem"))
    s = ChunkSender(f"https://127.0.0.1:{port}", tls=tls)
    for i in range(5):
        s.push(pb.Chunk(trajectory=i))
    assert s.close(timeout=30)
    assert mem.stored == list(range(5))
    c = MemoryClient(f"localhost:{port}", tls=Tls(read("ca.pem"), "localhost"))
    assert c.stats().size == 5
    c.close()


def test_plaintext_or_a_wrong_name_is_refused(tls_server):
    _, port = tls_server
    with pytest.raises(grpc.RpcError):
        MemoryClient(f"127.0.0.1:{port}", timeout=3).stats()
    with pytest.raises(grpc.RpcError):
        MemoryClient(f"127.0.0.1:{port}", timeout=3, tls=Tls(read("ca.pem"), "elsewhere.example")).stats()


def test_tls_input_errors_are_clear(tmp_path):
    with pytest.raises(ValueError, match="--tls-ca"):
        target("https://127.0.0.1:1")
    bad = tmp_path / "ca.pem"
    bad.write_text("not a certificate")
    with pytest.raises(ValueError, match="no PEM certificate"):
        Tls.from_files(str(bad))
    with pytest.raises(ValueError, match="reading the TLS CA"):
        Tls.from_files(str(tmp_path / "missing.pem"))
    assert Tls.from_files(None) is None or os.environ.get("HEC_TLS_CA")
