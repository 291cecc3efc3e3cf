"""gRPC clients of hec's services: :class:`MemoryClient` (queries and a pushing
:class:`ChunkSender`) and :class:`ParamsSubscriber` (keeps the newest parameter snapshot).

Addresses are ``host:port``, ``http://host:port`` (the form the Rust ``hec`` takes) or
``https://host:port`` (TLS: needs :class:`Tls`); :func:`parse_address` reads them all. A
bearer token (``--token-file`` on the servers) is sent as ``authorization: Bearer <token>`` on
every call; with :class:`Tls` (``--tls-ca``) the channel speaks TLS and checks the server's
certificate.
"""

from __future__ import annotations

import collections
import logging
import os
import queue
import threading
import time

from dataclasses import dataclass

import grpc
import numpy as np
from google.protobuf import json_format
from google.protobuf.descriptor import FieldDescriptor

from .proto import hec_pb2 as pb
from .proto import hec_pb2_grpc as pb_grpc

log = logging.getLogger("hec_gym")

MAX_MESSAGE = 64 * 1024 * 1024
#: Codes that mean the chunk itself is bad: it is dropped (and counted), never resent.
REJECTED = (grpc.StatusCode.INVALID_ARGUMENT, grpc.StatusCode.FAILED_PRECONDITION, grpc.StatusCode.OUT_OF_RANGE)
#: Codes after which retrying cannot help.
FATAL = (grpc.StatusCode.UNAUTHENTICATED, grpc.StatusCode.PERMISSION_DENIED, grpc.StatusCode.UNIMPLEMENTED)


@dataclass(frozen=True)
class Tls:
    """Client TLS, as hec's ``--tls-ca`` / ``--tls-domain``: the CA certificate (PEM) to trust
    and the name the server's certificate must carry (default: the address's host)."""

    ca_pem: bytes
    domain: str | None = None

    @staticmethod
    def from_files(ca: str | None, domain: str | None = None) -> "Tls | None":
        ca = ca or os.environ.get("HEC_TLS_CA")
        domain = domain or os.environ.get("HEC_TLS_DOMAIN")
        if not ca:
            return None
        try:
            with open(ca, "rb") as f:
                pem = f.read()
        except OSError as e:
            raise ValueError(f"reading the TLS CA {ca}: {e}") from None
        if b"BEGIN CERTIFICATE" not in pem:
            raise ValueError(f"{ca} holds no PEM certificate")
        return Tls(pem, domain)


#: Schemes an address may carry: ``http://`` and ``grpc://`` (plaintext; TLS under a
#: :class:`Tls`, as the Rust ``hec`` turns ``http://`` into ``https://`` with ``--tls-ca``) and
#: ``https://`` (TLS, which needs the CA certificate to trust).
SCHEMES = ("http", "https", "grpc")

ADDRESS_FORMS = "host:port, http://host:port or https://host:port"


@dataclass(frozen=True)
class Address:
    """A server address as :func:`parse_address` reads it."""

    host: str
    port: int
    #: The scheme given (lower case), or None for a bare ``host:port``.
    scheme: str | None = None

    @property
    def target(self) -> str:
        """``host:port`` (an IPv6 host in brackets), what grpcio connects to."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{host}:{self.port}"

    @property
    def tls(self) -> bool:
        """Whether the address itself asks for TLS (``https://``)."""
        return self.scheme == "https"


def parse_address(addr: str) -> Address:
    """Reads a server address: ``host:port``, ``http://host:port``, ``https://host:port`` (or
    ``grpc://host:port``); the host may be a name, an IPv4 address or an IPv6 one in brackets
    (``[::1]:50051``), and a trailing ``/`` is allowed. Anything else raises ValueError saying
    what is wrong."""
    text = addr.strip() if isinstance(addr, str) else ""
    if not text:
        raise ValueError(f"empty address: expected {ADDRESS_FORMS}")
    scheme = None
    rest = text
    if "://" in text:
        scheme, rest = text.split("://", 1)
        scheme = scheme.lower()
        if scheme not in SCHEMES:
            raise ValueError(f"address {addr!r}: unsupported scheme {scheme}://, expected {ADDRESS_FORMS}")
    if rest.endswith("/"):
        rest = rest[:-1]
    if any(c in rest for c in "/?#@") or any(c.isspace() for c in rest):
        raise ValueError(f"address {addr!r}: expected {ADDRESS_FORMS} (no path, user or query)")
    if rest.startswith("["):
        close = rest.find("]")
        host, after = (rest[1:close], rest[close + 1 :]) if close > 0 else ("", "")
        if not host or not after.startswith(":"):
            raise ValueError(f"address {addr!r}: expected [ipv6]:port")
        port = after[1:]
    else:
        host, sep, port = rest.rpartition(":")
        if not sep:
            raise ValueError(f"address {addr!r} has no port: expected {ADDRESS_FORMS}")
        if ":" in host:
            raise ValueError(f"address {addr!r}: expected {ADDRESS_FORMS} (an IPv6 host in brackets: [::1]:50051)")
        if not host:
            raise ValueError(f"address {addr!r} has no host: expected {ADDRESS_FORMS}")
    if not (port.isascii() and port.isdigit() and 0 < int(port) < 65536):
        raise ValueError(f"address {addr!r}: port {port!r} is not a number in 1..65535")
    return Address(host, int(port), scheme)


def target(addr: str, tls: "Tls | None" = None) -> str:
    """The ``host:port`` grpcio connects to for ``addr`` (any form :func:`parse_address`
    reads); an ``https://`` address without ``tls`` raises ValueError."""
    a = parse_address(addr)
    if a.tls and tls is None:
        raise ValueError(f"{addr} speaks TLS: pass --tls-ca (the CA certificate to trust)")
    return a.target


def channel(addr: str, tls: "Tls | None" = None) -> grpc.Channel:
    options = [
        ("grpc.max_send_message_length", MAX_MESSAGE),
        ("grpc.max_receive_message_length", MAX_MESSAGE),
        ("grpc.keepalive_time_ms", 20_000),
    ]
    if tls is None:
        return grpc.insecure_channel(target(addr), options=options)
    if tls.domain:
        options.append(("grpc.ssl_target_name_override", tls.domain))
    creds = grpc.ssl_channel_credentials(root_certificates=tls.ca_pem)
    return grpc.secure_channel(target(addr, tls), creds, options=options)


def _metadata(token: str | None):
    return (("authorization", f"Bearer {token}"),) if token else ()


def f32(a) -> bytes:
    return np.ascontiguousarray(a, dtype="<f4").tobytes()


def params_of(msg) -> tuple:
    """(version, {name: float32 vector}) of a ``hec.v1.ParamSet``."""
    nets = {}
    for n in msg.nets:
        if n.params and n.params_bf16:
            raise ValueError(f"net `{n.name}`: both params and params_bf16 are set")
        if n.params_bf16:
            # bfloat16: the upper 16 bits of each f32.
            if len(n.params_bf16) % 2:
                raise ValueError(f"net `{n.name}`: {len(n.params_bf16)} bytes is not a whole number of bfloat16")
            half = np.frombuffer(n.params_bf16, dtype="<u2").astype(np.uint32)
            nets[n.name] = (half << 16).view(np.float32)
            continue
        if len(n.params) % 4:
            raise ValueError(f"net `{n.name}`: {len(n.params)} bytes is not a whole number of f32")
        nets[n.name] = np.frombuffer(n.params, dtype="<f4").astype(np.float32)
    return int(msg.version), nets


_INT64_TYPES = frozenset(
    (FieldDescriptor.TYPE_INT64, FieldDescriptor.TYPE_UINT64, FieldDescriptor.TYPE_SINT64,
     FieldDescriptor.TYPE_FIXED64, FieldDescriptor.TYPE_SFIXED64)
)
_INT64_WRAPPERS = ("google.protobuf.Int64Value", "google.protobuf.UInt64Value")


def message_to_dict(msg) -> dict:
    """``msg`` as a JSON-ready dict: protobuf's JSON mapping (proto field names) with every
    field printed, also at its default value (``"size": 0`` on an empty memory, as ``hec
    query`` prints it; optional fields only when set), and 64-bit integers as ints, not the
    strings that mapping quotes them as (``"size": 15512``)."""
    try:
        d = json_format.MessageToDict(
            msg, preserving_proto_field_name=True, always_print_fields_with_no_presence=True
        )
    except TypeError:  # protobuf before 5.26
        d = json_format.MessageToDict(
            msg, preserving_proto_field_name=True, including_default_value_fields=True
        )
    return _ints(msg.DESCRIPTOR, d)


def _ints(descriptor, d: dict) -> dict:
    out = {}
    for name, value in d.items():
        f = descriptor.fields_by_name.get(name)
        if f is None:
            out[name] = value
        elif f.message_type is not None and f.message_type.GetOptions().map_entry:
            # JSON object keys stay strings; the values are converted.
            v = f.message_type.fields_by_name["value"]
            out[name] = {k: _int_value(v, x) for k, x in value.items()}
        elif f.is_repeated:
            out[name] = [_int_value(f, x) for x in value]
        else:
            out[name] = _int_value(f, value)
    return out


def _int_value(f, value):
    if f.type in _INT64_TYPES:
        return int(value)
    m = f.message_type
    if m is None:
        return value
    if m.full_name in _INT64_WRAPPERS:
        return int(value)
    if m.full_name.startswith("google.protobuf.") or not isinstance(value, dict):
        return value  # other well-known types keep their JSON forms
    return _ints(m, value)


class MemoryClient:
    """Queries of ``hec.v1.Memory`` (what ``hec query`` does, from Python)."""

    def __init__(self, addr: str, token: str | None = None, timeout: float = 10.0, tls: Tls | None = None):
        self.addr = addr
        self.channel = channel(addr, tls)
        self.stub = pb_grpc.MemoryStub(self.channel)
        self.metadata = _metadata(token)
        self.timeout = timeout

    def close(self) -> None:
        self.channel.close()

    def _call(self, method, request):
        return method(request, timeout=self.timeout, metadata=self.metadata)

    def stats(self):
        return self._call(self.stub.Stats, pb.StatsRequest())

    def register_actors(self, count: int = 1, name: str = "", patience_s: float = 600.0) -> int:
        """Actor ids no other actor of this memory holds: returns the first of ``count``
        consecutive ones. Retries while the server is away (UNAVAILABLE), for at most
        ``patience_s``; any other refusal raises at once."""
        import grpc

        deadline = time.monotonic() + patience_s
        wait = 0.1
        while True:
            try:
                r = self._call(self.stub.RegisterActors, pb.RegisterActorsRequest(count=count, name=name))
                if r.count != count or r.first_id < 1:
                    raise RuntimeError(f"the memory at {self.addr} answered {r.count} ids from {r.first_id} for {count} asked")
                return r.first_id
            except grpc.RpcError as e:
                if e.code() not in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED):
                    raise
                if time.monotonic() + wait > deadline:
                    raise RuntimeError(f"no actor ids from the memory at {self.addr} within {patience_s} s: {e.details()}") from e
                time.sleep(wait)
                wait = min(wait * 2, 5.0)

    def trajectory(self, trajectory_id: int):
        return self._call(self.stub.GetTrajectory, pb.GetTrajectoryRequest(id=trajectory_id))

    def top_k(self, k: int = 10):
        return list(self._call(self.stub.TopK, pb.TopKRequest(k=k)).trajectories)

    def list(self, option=None, min_reward=None, max_reward=None, recent=None, page_size=100):
        """Every matching trajectory summary, following the pages."""
        out, token = [], ""
        while True:
            req = pb.ListTrajectoriesRequest(page_size=page_size, page_token=token)
            if option is not None:
                req.option = option
            if min_reward is not None:
                req.min_reward = min_reward
            if max_reward is not None:
                req.max_reward = max_reward
            if recent is not None:
                req.recent = recent
            reply = self._call(self.stub.ListTrajectories, req)
            out.extend(reply.trajectories)
            token = reply.next_page_token
            if not token:
                return out

    def nearest(self, obs, k: int = 5):
        return list(self._call(self.stub.Nearest, pb.NearestRequest(obs=[float(x) for x in obs], k=k)).transitions)

    def insert(self, chunk):
        return self._call(self.stub.Insert, chunk)


#: Most bytes of chunk tensors one ``PushBatch`` message carries (well under the servers' limit).
BATCH_BYTES = 8 * 1024 * 1024


class ChunkSender:
    """Pushes chunks over one stream from a background thread, in order, at most ``window``
    unacknowledged; on a lost connection it reconnects (with backoff) and resends every
    unacknowledged chunk; a chunk the memory refuses (INVALID_ARGUMENT, FAILED_PRECONDITION,
    OUT_OF_RANGE) is dropped, counted and logged, and the rest are resent.

    With ``batch`` > 1 the stream is ``PushBatch``: the chunks queued when the stream takes the
    next message go together, up to ``batch`` of them (and ``BATCH_BYTES``), so that a process
    pushing many short chunks pays grpcio's per-message cost once per batch. A memory without
    ``PushBatch`` (UNIMPLEMENTED) gets ``Push``, one chunk per message. ``push_many`` queues
    several chunks with one wake-up of the thread (the vectorised actor's finished chunks)."""

    def __init__(
        self, addr: str, token: str | None = None, window: int = 2, buffer: int = 256, tls: Tls | None = None, batch: int = 1
    ):
        target(addr, tls)  # a bad address fails here, not in the sender's thread
        self.addr = addr
        self.tls = tls
        #: Most chunks per message (1: the Push stream).
        self.batch = max(1, batch)
        #: Chunks pushed but not yet acknowledged at most (queued and in flight): with the
        #: memory's rate limiter holding acknowledgements, this keeps the actor acting on fresh
        #: parameters instead of running ahead of the learner.
        self.window = max(1, window)
        self.metadata = _metadata(token)
        self.pending: queue.Queue = queue.Queue(maxsize=max(buffer, self.window))
        self.inflight: collections.deque = collections.deque()
        self.lock = threading.Lock()
        self.acked = 0
        #: Refused as bad (INVALID_ARGUMENT, OUT_OF_RANGE): dropped.
        self.rejected = 0
        #: Refused as out of order (FAILED_PRECONDITION) when first sent: dropped (the rest of
        #: an episode a restarted memory never saw begin).
        self.out_of_order = 0
        #: Resent after a lost connection and found already stored (FAILED_PRECONDITION on a
        #: resend: the memory stored it but the acknowledgement was lost).
        self.duplicates = 0
        self.reconnects = 0
        self.memory_size = 0
        self.fatal: str | None = None
        self.generation = 0
        self._closing = False
        self._idle = threading.Condition(self.lock)
        self.thread = threading.Thread(target=self._run, name="hec-push", daemon=True)
        self.thread.start()

    def push(self, chunk) -> None:
        """Queues a chunk; blocks while the buffer is full (backpressure)."""
        self._queue([chunk])

    def push_many(self, chunks) -> None:
        """Queues several chunks at once, waking the sender's thread once per ``window`` of
        them; blocks until the window has room."""
        chunks = list(chunks)
        for i in range(0, len(chunks), self.window):
            self._queue(chunks[i : i + self.window])

    def _queue(self, chunks: list) -> None:
        """Queues ``chunks`` (at most ``window``) once the window has room for all of them."""
        with self.lock:
            while len(self.inflight) + self.pending.qsize() + len(chunks) > self.window and not self.fatal:
                if not self.thread.is_alive():
                    self.fatal = self.fatal or "the sender thread stopped"
                    break
                self._idle.wait(0.1)
            if self.fatal:
                raise RuntimeError(f"pushing to {self.addr} failed: {self.fatal}")
            if self._closing:
                raise RuntimeError("push after close")
            for chunk in chunks:
                # Never full: the window is at most the buffer.
                self.pending.put_nowait(chunk)
            self._idle.notify_all()

    def close(self, timeout: float = 30.0) -> bool:
        """Waits until every queued chunk is acknowledged (True) or ``timeout`` passes."""
        deadline = time.monotonic() + timeout
        with self.lock:
            while (self.inflight or not self.pending.empty()) and not self.fatal:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._idle.wait(min(left, 0.1))
            done = not self.inflight and self.pending.empty()
            self._closing = True
            self._idle.notify_all()
        self.thread.join(timeout=5)
        return done

    def _requests(self, generation: int, resend):
        """The stream's messages: the chunks to resend, then each chunk as it is queued (Push),
        or what is queued at once in one ChunkBatch (PushBatch)."""
        batch = self.batch
        if batch == 1:
            yield from (c for c, _ in resend)
        else:
            for i in range(0, len(resend), batch):
                yield pb.ChunkBatch(chunks=[c for c, _ in resend[i : i + batch]])
        while True:
            with self.lock:
                # Taking chunks and checking that this stream is still the current one are
                # one step, so a stream that has ended never takes a chunk the next one needs.
                if self.generation != generation or self._closing:
                    return
                try:
                    chunk = self.pending.get_nowait()
                except queue.Empty:
                    self._idle.wait(0.05)
                    continue
                self.inflight.append([chunk, False])
                if batch == 1:
                    message = chunk
                else:
                    chunks, size = [chunk], len(chunk.obs) + len(chunk.next_obs)
                    while len(chunks) < batch and size < BATCH_BYTES:
                        try:
                            more = self.pending.get_nowait()
                        except queue.Empty:
                            break
                        self.inflight.append([more, False])
                        chunks.append(more)
                        size += len(more.obs) + len(more.next_obs)
                    message = pb.ChunkBatch(chunks=chunks)
            yield message

    def _acknowledged(self, acks) -> None:
        with self.lock:
            for ack in acks:
                if self.inflight:
                    self.inflight.popleft()
                self.acked += 1
                self.memory_size = ack.size
            self._idle.notify_all()

    def _run(self) -> None:
        try:
            self._stream_loop()
        except Exception as e:  # never leave push() waiting on a dead thread
            with self.lock:
                self.fatal = f"sender thread failed: {e!r}"
                self._idle.notify_all()
            log.exception("chunk sender failed")

    def _stream_loop(self) -> None:
        backoff = 0.05
        while True:
            with self.lock:
                if self._closing:
                    return
                self.generation += 1
                generation = self.generation
                for entry in self.inflight:
                    entry[1] = True  # resent: it may have been stored before the break
                resend = list(self.inflight)
            ch = channel(self.addr, self.tls)
            stub = pb_grpc.MemoryStub(ch)
            try:
                requests = self._requests(generation, resend)
                if self.batch == 1:
                    for ack in stub.Push(requests, metadata=self.metadata):
                        backoff = 0.05
                        self._acknowledged((ack,))
                else:
                    for reply in stub.PushBatch(requests, metadata=self.metadata):
                        backoff = 0.05
                        self._acknowledged(reply.acks)
                with self.lock:
                    if self._closing:
                        return
            except grpc.RpcError as e:
                code = e.code()
                if code == grpc.StatusCode.UNIMPLEMENTED and self.batch > 1:
                    log.warning("%s has no PushBatch: pushing one chunk per message", self.addr)
                    self.batch = 1
                    continue
                with self.lock:
                    if code in REJECTED and self.inflight:
                        bad, resent = self.inflight.popleft()
                        if code == grpc.StatusCode.FAILED_PRECONDITION and resent:
                            self.duplicates += 1
                        elif code == grpc.StatusCode.FAILED_PRECONDITION:
                            self.out_of_order += 1
                            log.warning("memory refused chunk (trajectory %d, first step %d) as out of order: %s",
                                        bad.trajectory, bad.first_step, e.details())
                        else:
                            self.rejected += 1
                            log.error("memory refused chunk (trajectory %d, first step %d): %s %s",
                                      bad.trajectory, bad.first_step, code.name, e.details())
                        self._idle.notify_all()
                        continue
                    if code in FATAL:
                        self.fatal = f"{code.name}: {e.details()}"
                        log.error("pushing stopped: %s", self.fatal)
                        self._idle.notify_all()
                        return
                self.reconnects += 1
                log.warning("push stream to %s lost (%s); resending in %.2fs", self.addr, code.name, backoff)
                time.sleep(backoff)
                backoff = min(backoff * 2, 2.0)
            finally:
                ch.close()


class Snapshots:
    """The newest parameter snapshot a background thread (``_run`` of a subclass) receives,
    for the actor loop to poll: what every parameter subscriber shares."""

    def __init__(self, thread_name: str):
        self.lock = threading.Lock()
        self.latest = None  # (version, nets)
        self.seq = 0
        self.received = 0
        self.errors = 0
        self.fatal: str | None = None
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name=thread_name, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        raise NotImplementedError

    def poll(self, seen: int):
        """``(seq, version, nets)`` of the newest snapshot if its sequence number is above
        ``seen`` (0: none seen yet), else None; never waits. Sequence numbers count accepted
        snapshots, so a restarted learner's lower versions still reach the actor."""
        with self.lock:
            if self.latest is not None and self.seq > seen:
                return (self.seq, *self.latest)
        return None

    def wait(self, timeout: float) -> bool:
        """Waits up to ``timeout`` seconds for a first snapshot."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.poll(0) is not None:
                return True
            time.sleep(0.05)
        return False

    def stop(self) -> None:
        self._stop.set()


class ParamsSubscriber(Snapshots):
    """Subscribes to ``hec.v1.Params`` in a background thread and keeps the newest snapshot;
    reconnects with backoff, asking only for versions newer than the one it has."""

    def __init__(self, addr: str, token: str | None = None, tls: Tls | None = None):
        target(addr, tls)  # a bad address fails here, not in the subscriber's thread
        self.addr = addr
        self.tls = tls
        self.metadata = _metadata(token)
        super().__init__("hec-params")

    def _run(self) -> None:
        backoff = 0.05
        while not self._stop.is_set():
            ch = channel(self.addr, self.tls)
            stub = pb_grpc.ParamsStub(ch)
            # From 0 on every (re)connect, as the Rust actors subscribe: a learner restarted
            # without a checkpoint counts its versions from 0 again.
            first = True
            try:
                for msg in stub.Subscribe(pb.SubscribeRequest(after_version=0), metadata=self.metadata):
                    if not msg.nets:
                        continue
                    snap = params_of(msg)
                    with self.lock:
                        # The first snapshot of a stream is the server's newest, whatever its
                        # version; later ones only when newer.
                        if first or self.latest is None or snap[0] > self.latest[0]:
                            self.latest = snap
                            self.seq += 1
                        self.received += 1
                    first = False
                    backoff = 0.05
                    if self._stop.is_set():
                        return
            except grpc.RpcError as e:
                if e.code() in FATAL:
                    self.fatal = f"{e.code().name}: {e.details()}"
                    log.error("parameter subscription stopped: %s", self.fatal)
                    return
                self.errors += 1
            except ValueError as e:
                self.errors += 1
                log.error("bad parameter snapshot: %s", e)
            finally:
                ch.close()
            self._stop.wait(backoff)
            backoff = min(backoff * 2, 2.0)
