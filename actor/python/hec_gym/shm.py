"""Chunks and parameters over iceoryx2 shared memory, for actors on the memory server's host:
what the Rust actors' ``--transport shm`` and ``--params shm`` speak, through iceoryx2's Python
bindings (the package ``iceoryx2``, the version of the Rust crate; extra ``shm``).

The services, in the namespace ``ns`` (``--shm-namespace``, default ``default``):

- ``hec/<ns>/chunks``, request-response of byte slices: a request is an encoded
  ``hec.v1.Chunk`` written into shared memory, its response an encoded ``hec.v1.ShmReply``
  with the gRPC status code the same chunk would get over gRPC (0: stored) and the
  acknowledgement;
- ``hec/<ns>/chunks-ready``, an event notified after each request (the memory server's
  WaitSet wakes up on it);
- ``hec/<ns>/params``, publish-subscribe of byte slices: every parameter snapshot the learner
  publishes (``hec.v1.ParamSet``); the newest reaches a late subscriber at once.

:class:`ShmChunkSender` and :class:`ShmParamsSubscriber` have the interfaces of the gRPC
:class:`~hec_gym.client.ChunkSender` and :class:`~hec_gym.client.ParamsSubscriber`, so the
actor loop takes either.
"""

from __future__ import annotations

import collections
import ctypes
import logging
import time

from .client import Snapshots, params_of
from .proto import hec_pb2 as pb

log = logging.getLogger("hec_gym")

#: Requests a client may have unanswered: what the memory server sizes its chunk service for
#: (the Rust side's MAX_IN_FLIGHT).
MAX_IN_FLIGHT = 16

#: gRPC status codes in a ShmReply.
OK, INVALID_ARGUMENT, RESOURCE_EXHAUSTED, FAILED_PRECONDITION, OUT_OF_RANGE = 0, 3, 8, 9, 11


def _iox():
    try:
        import iceoryx2
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise RuntimeError("--transport shm needs the iceoryx2 package: pip install 'hec-gym[shm]'") from e
    # Its own log: warnings and worse (not the note that no config file was found).
    iceoryx2.set_log_level_from_env_or(iceoryx2.LogLevel.Warn)
    return iceoryx2


def _open(what, open_service, patience_s: float):
    """``open_service()`` until it succeeds or ``patience_s`` passes (the server may be
    starting)."""
    deadline = time.monotonic() + patience_s
    while True:
        try:
            return open_service()
        except Exception as e:  # iceoryx2 raises its own exception types per failure
            if time.monotonic() >= deadline:
                raise RuntimeError(f"shared memory: cannot open {what}: {e!r} (is the server running with --shm?)") from e
            time.sleep(0.1)


class ShmChunkSender:
    """Pushes chunks to the memory server over shared memory, at most ``window`` unanswered.
    A chunk the memory refuses as bad (INVALID_ARGUMENT, OUT_OF_RANGE) or out of order
    (FAILED_PRECONDITION) is dropped and counted; one it has no room for now
    (RESOURCE_EXHAUSTED: the learner is behind) is sent again after a pause, as the gRPC sender
    retries; any other code stops the sender with the memory's message."""

    def __init__(self, namespace: str = "default", window: int = 2, patience_s: float = 30.0):
        iox2 = _iox()
        self.namespace = namespace
        self.window = max(1, min(window, MAX_IN_FLIGHT))
        self._node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
        u8 = iox2.Slice[ctypes.c_uint8]
        chunks = _open(
            f"hec/{namespace}/chunks",
            lambda: self._node.service_builder(iox2.ServiceName.new(f"hec/{namespace}/chunks"))
            .request_response(u8, u8)
            .open(),
            patience_s,
        )
        self._client = (
            chunks.client_builder()
            .initial_max_slice_len(1 << 16)
            .allocation_strategy(iox2.AllocationStrategy.PowerOfTwo)
            .create()
        )
        ready = _open(
            f"hec/{namespace}/chunks-ready",
            lambda: self._node.service_builder(iox2.ServiceName.new(f"hec/{namespace}/chunks-ready")).event().open(),
            patience_s,
        )
        self._notifier = ready.notifier_builder().create()
        #: (pending response, encoded chunk) in the order sent.
        self._inflight: collections.deque = collections.deque()
        self.acked = 0
        self.rejected = 0
        self.out_of_order = 0
        self.duplicates = 0
        self.busy_retries = 0
        self.memory_size = 0

    def push(self, chunk) -> None:
        """Sends a chunk; blocks while ``window`` chunks are unanswered (backpressure)."""
        self._send(chunk.SerializeToString())

    def push_many(self, chunks) -> None:
        for c in chunks:
            self.push(c)

    def _send(self, data: bytes) -> None:
        while len(self._inflight) >= self.window:
            self._collect(block=True)
        self._inflight.append((self._request(data), data))

    def _request(self, data: bytes):
        """Sends ``data`` as a request and wakes the memory server; returns the pending
        response."""
        request = self._client.loan_slice_uninit(len(data))
        ctypes.memmove(request.payload_ptr, data, len(data))
        pending = request.assume_init().send()
        self._notifier.notify()
        return pending

    def _collect(self, block: bool, timeout: float = 60.0) -> None:
        """Takes the replies that have come (with ``block``, at least the oldest one)."""
        deadline = time.monotonic() + timeout
        pause = 0.0002
        while self._inflight:
            pending, data = self._inflight[0]
            response = pending.receive()
            if response is None:
                if not block:
                    return
                if time.monotonic() > deadline:
                    raise RuntimeError(f"shared memory: no reply from the memory server in {timeout:.0f} s")
                time.sleep(pause)
                pause = min(pause * 2, 0.01)
                continue
            payload = response.payload()
            reply = pb.ShmReply.FromString(ctypes.string_at(payload.data_ptr, payload.number_of_elements))
            del response
            self._inflight.popleft()
            block = False  # the oldest is in: take the rest only if there
            if reply.code == OK:
                self.acked += 1
                self.memory_size = reply.ack.size
            elif reply.code == RESOURCE_EXHAUSTED:
                self.busy_retries += 1
                time.sleep(0.05)
                # Again, ahead of anything not yet sent.
                self._inflight.appendleft((self._request(data), data))
            elif reply.code in (INVALID_ARGUMENT, OUT_OF_RANGE):
                self.rejected += 1
                log.warning("memory refused a chunk: %s", reply.message)
            elif reply.code == FAILED_PRECONDITION:
                self.out_of_order += 1
                log.warning("memory refused a chunk out of order: %s", reply.message)
            else:
                raise RuntimeError(f"shared memory: the memory server answered code {reply.code}: {reply.message}")

    def close(self, timeout: float = 30.0) -> bool:
        """Waits until every chunk is answered (True) or ``timeout`` passes."""
        deadline = time.monotonic() + timeout
        try:
            while self._inflight and time.monotonic() < deadline:
                self._collect(block=True, timeout=max(0.0, deadline - time.monotonic()))
        except RuntimeError as e:
            log.warning("%s", e)
        return not self._inflight


class ShmParamsSubscriber(Snapshots):
    """Subscribes to the learner's parameters over shared memory in a background thread and
    keeps the newest snapshot (as the gRPC ParamsSubscriber does)."""

    def __init__(self, namespace: str = "default", patience_s: float = 30.0):
        self._iox = _iox()
        self.namespace = namespace
        self._patience = patience_s
        super().__init__("hec-params-shm")

    def stop(self) -> None:
        super().stop()
        self.thread.join(timeout=5)

    def _run(self) -> None:
        iox2 = self._iox
        try:
            # iceoryx2 ports live on the thread that made them.
            node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
            name = f"hec/{self.namespace}/params"
            service = _open(
                name,
                lambda: node.service_builder(iox2.ServiceName.new(name))
                .publish_subscribe(iox2.Slice[ctypes.c_uint8])
                .open(),
                self._patience,
            )
            subscriber = service.subscriber_builder().create()
        except Exception as e:
            with self.lock:
                self.fatal = str(e)
            log.error("%s", e)
            return
        while not self._stop.is_set():
            sample = subscriber.receive()
            if sample is None:
                time.sleep(0.005)
                continue
            payload = sample.payload()
            raw = ctypes.string_at(payload.data_ptr, payload.number_of_elements)
            del sample
            try:
                msg = pb.ParamSet.FromString(raw)
            except Exception:
                self.errors += 1
                continue
            if not msg.nets:
                continue
            snap = params_of(msg)
            with self.lock:
                if self.latest is None or snap[0] != self.latest[0]:
                    self.latest = snap
                    self.seq += 1
                self.received += 1
