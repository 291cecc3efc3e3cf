"""The hec-gym command line: addresses in every form hec takes, query output with 64-bit
integers as JSON numbers, and the progress of `hec-gym train` on stderr beside its JSON on
stdout (against a stand-in for the hec binary, tests/fake_hec.py, and with the real one when
there is one)."""

import io
import json
import pathlib
import re
import subprocess
import sys
from concurrent import futures

import grpc
import pytest

from hec_gym import cli
from hec_gym.client import Address, MemoryClient, message_to_dict, parse_address, target
from hec_gym.progress import TrainProgress
from hec_gym.proto import hec_pb2 as pb
from hec_gym.proto import hec_pb2_grpc as pb_grpc

TESTS = pathlib.Path(__file__).resolve().parent
PROGRESS = re.compile(r"^hec-gym train: episodes (\d+)/(\d+), (\d+) steps, (\d+) steps/s", re.M)


# --- addresses -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "addr, host, port, scheme",
    [
        ("127.0.0.1:50051", "127.0.0.1", 50051, None),
        ("http://127.0.0.1:50051", "127.0.0.1", 50051, "http"),
        ("https://memhost:50051", "memhost", 50051, "https"),
        ("grpc://memhost:50051", "memhost", 50051, "grpc"),
        ("HTTP://hec-memory:50051/", "hec-memory", 50051, "http"),
        (" localhost:1 ", "localhost", 1, None),
        ("[::1]:50051", "::1", 50051, None),
        ("http://[::1]:50051", "::1", 50051, "http"),
    ],
)
def test_addresses_with_and_without_a_scheme(addr, host, port, scheme):
    a = parse_address(addr)
    assert a == Address(host, port, scheme)
    assert a.tls == (scheme == "https")
    assert a.target == (f"[{host}]:{port}" if ":" in host else f"{host}:{port}")


@pytest.mark.parametrize(
    "addr, reason",
    [
        ("ftp://127.0.0.1:50051", "unsupported scheme ftp://"),
        ("unix:///tmp/hec.sock", "unsupported scheme unix://"),
        ("127.0.0.1", "has no port"),
        ("http://127.0.0.1", "has no port"),
        ("http://127.0.0.1:50051/hec", "no path"),
        ("127.0.0.1:0", "not a number in 1..65535"),
        ("127.0.0.1:65536", "not a number in 1..65535"),
        ("127.0.0.1:http", "not a number in 1..65535"),
        (":50051", "has no host"),
        ("::1:50051", "IPv6 host in brackets"),
        ("", "empty address"),
    ],
)
def test_bad_addresses_say_what_is_wrong(addr, reason):
    with pytest.raises(ValueError, match=re.escape(reason)):
        parse_address(addr)


def test_target_drops_the_scheme_and_https_asks_for_the_ca():
    assert target("http://127.0.0.1:50051") == "127.0.0.1:50051"
    assert target("127.0.0.1:50051") == "127.0.0.1:50051"
    with pytest.raises(ValueError, match="--tls-ca"):
        target("https://127.0.0.1:50051")
    assert target("https://127.0.0.1:50051", tls=object()) == "127.0.0.1:50051"


@pytest.mark.parametrize("command", [["query", "stats"], ["actor", "--env", "CartPole-v1", "--config", "x.toml"]])
def test_address_flags_refuse_a_bad_scheme_before_connecting(command, capsys):
    with pytest.raises(SystemExit) as e:
        cli.parser().parse_args(command + ["--memory", "ftp://127.0.0.1:50051"])
    assert e.value.code == 2
    assert "argument --memory: address 'ftp://127.0.0.1:50051': unsupported scheme ftp://" in capsys.readouterr().err
    if command[0] == "actor":
        args = cli.parser().parse_args(command + ["--memory", "http://h:1", "--params", "https://h:2"])
        assert (args.memory, args.params) == ("http://h:1", "https://h:2")
        assert cli.parser().parse_args(command + ["--params", "shm"]).params == "shm"
        with pytest.raises(SystemExit):
            cli.parser().parse_args(command + ["--params", "ftp://h:2"])


# --- query output ----------------------------------------------------------------------------


def test_64_bit_integers_convert_to_json_numbers():
    stats = pb.StatsReply(size=15512, capacity=1 << 20, trajectories=3, option_usage=[7, 0, 2], inserts_per_s=1.5,
                          acting_version=(1 << 64) - 1)
    d = message_to_dict(stats)
    assert d["size"] == 15512 and isinstance(d["size"], int)
    assert d["acting_version"] == (1 << 64) - 1
    assert d["option_usage"] == [7, 0, 2] and all(isinstance(x, int) for x in d["option_usage"])
    assert d["inserts_per_s"] == 1.5
    assert json.loads(json.dumps(d)) == d
    # Nested and repeated messages, bytes still base64 as protobuf's mapping has them.
    t = pb.Trajectory(total_reward=2.0, finished=True)
    t.steps.trajectory = (5 << 40) | 3
    t.steps.versions.extend([1, 2])
    t.steps.flags = b"\x01"
    d = message_to_dict(t)
    assert d["steps"]["trajectory"] == (5 << 40) | 3 and d["steps"]["versions"] == [1, 2]
    assert d["steps"]["flags"] == "AQ=="
    top = message_to_dict(pb.ListTrajectoriesReply(trajectories=[pb.TrajectorySummary(id=(2 << 40) | 9, last_seq=4)]))
    first = top["trajectories"][0]
    assert first["id"] == (2 << 40) | 9 and first["last_seq"] == 4
    # Fields at their default values are printed too, as hec query prints them.
    assert first["stored_steps"] == 0 and first["finished"] is False
    near = message_to_dict(pb.Transition(trajectory=(1 << 40) | 1, step=3, obs=[0.5]))
    assert near["trajectory"] == (1 << 40) | 1 and near["obs"] == [0.5]


class Memory(pb_grpc.MemoryServicer):
    def Stats(self, request, context):
        return pb.StatsReply(size=15512, capacity=100000, trajectories=2)

    def TopK(self, request, context):
        return pb.ListTrajectoriesReply(
            trajectories=[pb.TrajectorySummary(id=(1 << 40) | i, stored_steps=10 + i) for i in range(request.k)]
        )


@pytest.fixture()
def memory_port():
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
    pb_grpc.add_MemoryServicer_to_server(Memory(), server)
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    yield port
    server.stop(0)


@pytest.mark.parametrize("form", ["{}", "http://{}", "grpc://{}/"])
def test_query_prints_numbers_at_any_address_form(memory_port, form, capsys):
    addr = form.format(f"127.0.0.1:{memory_port}")
    assert cli.main(["query", "stats", "--memory", addr]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert {k: stats[k] for k in ("size", "capacity", "trajectories")} == {
        "size": 15512,
        "capacity": 100000,
        "trajectories": 2,
    }
    # Zero counters are there (not left out as protobuf's JSON mapping would), as ints.
    assert stats["inserted"] == 0 and isinstance(stats["snapshots"], int)
    assert cli.main(["query", "topk", "--k", "2", "--memory", addr]) == 0
    top = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [t["id"] for t in top] == [(1 << 40), (1 << 40) | 1]
    c = MemoryClient(addr)
    assert c.stats().size == 15512
    c.close()


def test_https_without_a_ca_is_refused_before_any_thread_starts():
    from hec_gym.client import ChunkSender, ParamsSubscriber

    for make in (MemoryClient, ChunkSender, ParamsSubscriber):
        with pytest.raises(ValueError, match="--tls-ca"):
            make("https://127.0.0.1:1")


# --- train progress --------------------------------------------------------------------------


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_progress_counts_new_episodes_and_prints_every_interval(tmp_path):
    path = tmp_path / "episodes.jsonl"
    path.write_text(json.dumps({"steps": 999, "return": 999.0}) + "\n")  # an earlier run's
    clock, out = Clock(), io.StringIO()
    p = TrainProgress(str(path), total_episodes=20, out=out, interval=5.0, clock=clock)
    p.tick()
    assert out.getvalue() == ""
    with open(path, "a") as f:
        for i in range(12):
            f.write(json.dumps({"episode": i, "steps": 10 + i, "return": float(i), "version": i // 4, "actor": 1}) + "\n")
        f.write('{"episode": 12, "ste')  # still being written
    clock.now += 2.0
    p.tick()
    assert out.getvalue() == "" and p.episodes == 12
    clock.now += 3.0
    p.tick()
    line = out.getvalue()
    steps = sum(10 + i for i in range(12))
    # Mean of the last 10 returns: 2..11.
    assert line == f"hec-gym train: episodes 12/20, {steps} steps, {steps / 5:.0f} steps/s, mean return (last 10) 6.5, version 2, 5 s\n"
    with open(path, "a") as f:
        f.write('ps": 5, "return": 20.0, "version": 3}\n')
    clock.now += 1.0
    p.finish()
    assert out.getvalue().splitlines()[-1].startswith(f"hec-gym train: episodes 13/20, {steps + 5} steps")
    assert out.getvalue().endswith("mean return (last 10) 8.3, version 3, 6 s (done)\n")


def fake_hec(tmp_path) -> str:
    exe = tmp_path / "hec"
    exe.write_text(f"#!{sys.executable}\nimport sys\nsys.path.insert(0, {str(TESTS)!r})\n"
                   "import fake_hec\nsys.exit(fake_hec.main(sys.argv[1:]))\n")
    exe.chmod(0o755)
    return str(exe)


def train(hec, out, *extra, timeout=300):
    cmd = [sys.executable, "-m", "hec_gym.cli", "train", "CartPole-v1", "--hec", hec, "--out", str(out), *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=out)


def check_summaries(stdout, actors, episodes):
    summaries = [json.loads(line) for line in stdout.splitlines()]
    assert len(summaries) == actors
    assert sorted(s["actor"] for s in summaries) == list(range(1, actors + 1))
    assert all(s["episodes"] == episodes and s["rejected_chunks"] == 0 for s in summaries)
    return summaries


def test_train_prints_progress_on_stderr_and_json_on_stdout(tmp_path):
    r = train(fake_hec(tmp_path), tmp_path, "--actors", "2", "--episodes", "30", "--progress-s", "0.2")
    assert r.returncode == 0, r.stderr
    summaries = check_summaries(r.stdout, 2, 30)
    lines = PROGRESS.findall(r.stderr)
    # At least the last line; the periodic ones depend on how fast the fake actors run (they
    # can finish within one --progress-s), and TrainProgress's own test drives them by its clock.
    assert len(lines) >= 1, r.stderr
    assert all(total == "60" for _, total, _, _ in lines)
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("hec-gym train: episodes 60/60, ") and last.endswith("(done)"), r.stderr
    assert "mean return (last 10)" in last
    assert int(PROGRESS.search(last).group(3)) == sum(s["steps"] for s in summaries)
    assert "hec-gym train: memory server on 127.0.0.1:" in r.stderr
    # --quiet: nothing of its own on stderr, the same JSON on stdout.
    q = train(fake_hec(tmp_path), tmp_path, "--actors", "1", "--episodes", "3", "--quiet")
    assert q.returncode == 0, q.stderr
    check_summaries(q.stdout, 1, 3)
    assert "hec-gym train" not in q.stderr


def test_train_with_the_hec_binary_prints_progress(tmp_path):
    from conftest import hec_binary

    hec = hec_binary()  # skips without one
    r = train(hec, tmp_path, "--actors", "1", "--episodes", "20", "--progress-s", "1")
    assert r.returncode == 0, r.stderr
    summaries = check_summaries(r.stdout, 1, 20)
    assert summaries[0]["acked_chunks"] > 0
    last = r.stderr.strip().splitlines()[-1]
    assert PROGRESS.match(last) and last.startswith("hec-gym train: episodes 20/20, ") and last.endswith("(done)"), r.stderr
