"""The Python actor over iceoryx2 shared memory (hec_gym.shm) against a real `hec memory-server
--shm` and `hec learner --shm`: chunks pushed as requests of the chunk service are stored (the
memory's own count and its trajectory list agree with the episodes run), parameters come from
the learner's shared-memory publisher, and a memory server without --shm is a clear error."""

import os
import time

import pytest

from hec_gym import cli
from hec_gym.actor import run_remote
from hec_gym.client import MemoryClient, ParamsSubscriber

from conftest import hec_binary


def resolved_cartpole(hec, tmp_path):
    # Training starts after 100 transitions, so that a dozen short episodes see it.
    user = tmp_path / "user.toml"
    user.write_text("[train]\nlearning_starts = 100\n")
    out = tmp_path / "resolved.toml"
    cli.resolve_config(hec, "CartPole-v1", "optionem", str(user), {}, None, str(tmp_path / "in.toml"), str(out))
    return str(out)


def test_a_python_actor_pushes_and_takes_parameters_over_shared_memory(tmp_path):
    hec = hec_binary()
    ns = f"pytest-shm-{os.getpid()}"
    resolved = resolved_cartpole(hec, tmp_path)
    cfg = cli.load_config(resolved)
    common = ["--algo", "optionem", "--config", resolved, "--shm", "--shm-namespace", ns]
    episodes_jsonl = tmp_path / "episodes.jsonl"
    with cli.local_servers(hec, common, str(tmp_path)) as (mem, par):
        summary = run_remote(
            "CartPole-v1", cfg, mem, "shm", actor_id=9, episodes=12, seed=1, wait_params_s=30.0,
            transport="shm", shm_namespace=ns, episodes_jsonl=str(episodes_jsonl),
        )
        # The learner trains on what arrived, on its own clock: wait (over gRPC) until it has
        # published a trained snapshot, then act with it over shared memory.
        trained = ParamsSubscriber(par)
        try:
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline:
                newest = trained.poll(0)
                if newest is not None and newest[1] > 0:
                    break
                time.sleep(0.05)
            else:
                pytest.fail("the learner published no trained snapshot within 60 s")
        finally:
            trained.stop()
        later = run_remote(
            "CartPole-v1", cfg, mem, "shm", actor_id=10, episodes=2, seed=2, wait_params_s=30.0,
            transport="shm", shm_namespace=ns,
        )
        c = MemoryClient(mem)
        try:
            stats = c.stats()
            listed = c.list(page_size=1000)
        finally:
            c.close()
    steps = summary.steps + later.steps
    assert summary.episodes == 12 and summary.rejected_chunks == 0 and summary.out_of_order_chunks == 0
    assert summary.acked_chunks > 0 and later.rejected_chunks == 0
    # Every step of every episode is in the memory, from these two actors only.
    assert stats.inserted == steps, (stats.inserted, steps)
    assert {t.id >> 40 for t in listed} == {9, 10}
    assert len(listed) == 14
    # The learner's snapshots arrived over shared memory and were acted with: the first
    # actor's from the start, the second's a trained one.
    assert summary.params_received > 0
    assert later.params_received > 0 and later.final_version > 0


def test_without_a_shared_memory_server_the_sender_says_so():
    from hec_gym.shm import ShmChunkSender

    with pytest.raises(RuntimeError, match="is the server running with --shm"):
        ShmChunkSender(f"nobody-{os.getpid()}", patience_s=0.3)
