"""``hec-gym``: Gymnasium environments for hec.

    hec-gym spec ENV                 the [env] section hec memory-server / learner take
    hec-gym actor --env ENV ...      one actor process (push over gRPC, parameters over gRPC;
                                     --num-envs N steps N copies at once)
    hec-gym random ENV               scores of a random policy
    hec-gym query stats|topk|...     memory contents, from Python
    hec-gym configure ENV --out F    the resolved configuration for servers started elsewhere
    hec-gym train ENV                memory server, learner and actors on this machine
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import time

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    import tomli as tomllib

from .client import ADDRESS_FORMS, Tls, parse_address

log = logging.getLogger("hec_gym")


def address(text: str) -> str:
    """argparse type of an address flag: ``text`` unchanged once :func:`parse_address` reads
    it (so ``https://`` still asks for TLS), else the reason as argparse's error."""
    try:
        parse_address(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def params_address(text: str) -> str:
    """An address, or ``shm`` (parameters over shared memory)."""
    return text if text == "shm" else address(text)


def _kwargs(text: str | None) -> dict:
    if not text:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise SystemExit(f"--env-kwargs is not JSON: {e}")
    if not isinstance(value, dict):
        raise SystemExit("--env-kwargs must be a JSON object")
    return value


def _token(path: str | None) -> str | None:
    path = path or os.environ.get("HEC_TOKEN_FILE")
    if not path:
        return None
    with open(path, encoding="utf-8") as f:
        token = f.read().strip()
    if not token:
        raise SystemExit(f"token file {path} is empty")
    return token


def cmd_spec(args) -> int:
    from . import envs

    env = envs.make(args.env, **_kwargs(args.env_kwargs))
    try:
        shape = envs.shape_of(env)
        steps = envs.max_steps_of(env, args.max_steps)
    finally:
        env.close()
    sys.stdout.write(envs.spec_toml(args.env, shape, steps))
    return 0


def cmd_layout(args) -> int:
    from . import envs

    env = envs.make(args.env, **_kwargs(args.env_kwargs))
    try:
        print(json.dumps(envs.layout(env)))
    finally:
        env.close()
    return 0


def cmd_random(args) -> int:
    """Scores of a uniformly random policy: the baseline the Atari literature reports beside
    its agents (the game's own score, ``info["game_score"]``, or the episode's return)."""
    from . import atari, envs

    if args.games < 1:
        raise SystemExit("--games must be at least 1")
    env = envs.make(args.env, **_kwargs(args.env_kwargs))
    env.action_space.seed(args.seed)
    scores, steps, ret = [], 0, 0.0
    try:
        env.reset(seed=args.seed)
        while len(scores) < args.games:
            _, reward, terminated, truncated, info = env.step(env.action_space.sample())
            steps += 1
            ret += float(reward)
            if terminated or truncated:
                if "game_score" in info:
                    scores.append(float(info["game_score"]))
                elif not atari.is_atari(args.env):
                    scores.append(ret)
                ret = 0.0
                # No seed: a seeded reset starts a new game, an unseeded one after a lost life
                # goes on with the same game (hec_gym.atari's episodic life).
                env.reset()
    finally:
        env.close()
    print(json.dumps({"env": args.env, "games": len(scores), "steps": steps, "scores": scores, "mean_score": sum(scores) / len(scores)}))
    return 0


def _load_config(path: str) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as e:
        raise SystemExit(f"reading config {path}: {e}")
    except tomllib.TOMLDecodeError as e:
        raise SystemExit(f"config {path} is not TOML: {e}")


def load_config(path: str, resolve: bool = False, hec: str | None = None) -> dict:
    """The configuration in ``path``: as it is (a resolved one, what `hec config` prints), or
    with ``resolve`` as written (a ConfigMap's hec.toml), resolved by `hec config` first."""
    if not resolve:
        return _load_config(path)
    r = subprocess.run([_hec_binary(hec), "config", "--config", path], capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"hec config refused {path}:\n{r.stderr}")
    return tomllib.loads(r.stdout)


def cmd_actor(args) -> int:
    from .actor import run_remote

    cfg = load_config(args.config, args.resolve, args.hec)
    if args.id is None:
        from .client import MemoryClient

        c = MemoryClient(args.memory, token=_token(args.token_file), tls=Tls.from_files(args.tls_ca, args.tls_domain))
        try:
            args.id = c.register_actors(1, socket.gethostname())
        finally:
            c.close()
        log.info("actor id %d from the memory server", args.id)
    if not 1 <= args.id < 1 << 24:
        raise SystemExit("--id must lie in 1..16777216")
    if args.num_envs < 1:
        raise SystemExit("--num-envs must be at least 1")
    if args.steps is not None and args.steps < 1:
        raise SystemExit("--steps must be at least 1")
    if args.episodes is None and args.steps is None:
        args.episodes = 100
    summary = run_remote(
        env_id=args.env,
        cfg=cfg,
        memory=args.memory,
        params_addr=args.params,
        actor_id=args.id,
        episodes=args.episodes,
        seed=args.seed if args.seed is not None else args.id,
        token=_token(args.token_file),
        env_kwargs=_kwargs(args.env_kwargs),
        episodes_jsonl=args.episodes_jsonl,
        trace_dims=tuple(int(d) for d in args.trace_dims.split(",")) if args.trace_dims else (),
        trace_last=args.trace_last,
        wait_params_s=args.wait_params_s,
        learning_starts=args.learning_starts,
        tls=Tls.from_files(args.tls_ca, args.tls_domain),
        num_envs=args.num_envs,
        steps=args.steps,
        transport=args.transport,
        shm_namespace=args.shm_namespace,
    )
    result = {
        "actor": args.id,
        "env": args.env,
        "transport": args.transport,
        "steps": summary.steps,
        "episodes": summary.episodes,
        "seconds": summary.seconds,
        "steps_per_s": summary.steps / summary.seconds if summary.seconds > 0 else 0.0,
        "acked_chunks": summary.acked_chunks,
        "rejected_chunks": summary.rejected_chunks,
        "out_of_order_chunks": summary.out_of_order_chunks,
        "duplicate_chunks": summary.duplicate_chunks,
        "final_version": summary.final_version,
        "params_received": summary.params_received,
        "num_envs": args.num_envs,
        "push_seconds": summary.push_seconds,
    }
    if hasattr(summary, "env_seconds"):
        scores = summary.game_scores
        result.update(
            cut_episodes=summary.cut_episodes,
            env_seconds=summary.env_seconds,
            policy_seconds=summary.policy_seconds,
            games=len(scores),
            mean_game_score=sum(scores) / len(scores) if scores else None,
        )
    if args.trace_out and summary.trace:
        with open(args.trace_out, "w", encoding="utf-8") as f:
            json.dump(summary.trace, f)
    print(json.dumps(result), flush=True)
    return 1 if summary.rejected_chunks else 0


def cmd_query(args) -> int:
    from .client import MemoryClient, message_to_dict

    c = MemoryClient(args.memory, token=_token(args.token_file), tls=Tls.from_files(args.tls_ca, args.tls_domain))
    try:
        if args.what == "stats":
            out = [c.stats()]
        elif args.what == "topk":
            out = c.top_k(args.k)
        elif args.what == "list":
            out = c.list(option=args.option, min_reward=args.min_reward, recent=args.recent)
        elif args.what == "trajectory":
            if args.id is None:
                raise SystemExit("trajectory needs --id")
            out = [c.trajectory(args.id)]
        else:  # nearest
            if not args.obs:
                raise SystemExit("nearest needs --obs x,y,...")
            out = c.nearest([float(x) for x in args.obs.split(",")], args.k)
    finally:
        c.close()
    for m in out:
        print(json.dumps(message_to_dict(m)))
    return 0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_health(hec: str, addr: str, proc: subprocess.Popen, seconds: float = 60.0) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"{' '.join(proc.args[:2])} exited with {proc.returncode}")
        r = subprocess.run([hec, "health", "--addr", f"http://{addr}", "--timeout", "1"], capture_output=True)
        if r.returncode == 0:
            return
        time.sleep(0.2)
    raise SystemExit(f"nothing serving on {addr} after {seconds:.0f}s")


def _hec_binary(path: str | None) -> str:
    hec = path or shutil.which("hec")
    if not hec:
        raise SystemExit("no `hec` binary: pass --hec target/release/hec (cargo build --release)")
    return hec


def resolve_config(hec: str, env_id: str, algo: str, config: str | None, kwargs: dict,
                   max_steps: int | None, partial: str, resolved: str) -> None:
    """Writes ``config`` (a hec TOML without an [env] section, or nothing) with the [env]
    section of ``env_id`` appended to ``partial``, and what ``hec config`` resolves it to (the
    file every process reads) to ``resolved``."""
    from . import envs

    env = envs.make(env_id, **kwargs)
    try:
        spec = envs.spec_toml(env_id, envs.shape_of(env), envs.max_steps_of(env, max_steps))
    finally:
        env.close()
    user = ""
    if config:
        with open(config, encoding="utf-8") as f:
            user = f.read()
        if "env" in tomllib.loads(user):
            raise SystemExit(f"{config} has an [env] section: hec-gym writes it from the environment")
    with open(partial, "w", encoding="utf-8") as f:
        f.write(user + "\n" + spec)
    r = subprocess.run([hec, "config", "--algo", algo, "--config", partial], capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"hec config refused the configuration:\n{r.stderr}")
    # Written whole under a temporary name, then renamed: a reader never sees half a file.
    with open(resolved + ".part", "w", encoding="utf-8") as f:
        f.write(r.stdout)
    os.replace(resolved + ".part", resolved)


def cmd_configure(args) -> int:
    """The resolved configuration of hec on a Gymnasium environment, for processes started
    elsewhere (the compose stack's gym profile starts its memory server and learner on it)."""
    out_dir = os.path.dirname(os.path.abspath(args.out))
    os.makedirs(out_dir, exist_ok=True)
    resolve_config(_hec_binary(args.hec), args.env, args.algo, args.config, _kwargs(args.env_kwargs),
                   args.max_steps, args.out + ".in.toml", args.out)
    log.info("wrote %s for %s", args.out, args.env)
    return 0


def cmd_train(args) -> int:
    """Memory server, learner and ``--actors`` actor processes on loopback, until the actors
    have run their episodes; the learner's nets end in ``--out``/checkpoint.json."""
    from .progress import TrainProgress

    hec = _hec_binary(args.hec)
    if not args.progress_s > 0:
        raise SystemExit("--progress-s must be positive")

    def say(text: str) -> None:
        if not args.quiet:
            print(f"hec-gym train: {text}", file=sys.stderr, flush=True)

    os.makedirs(args.out, exist_ok=True)
    resolved = os.path.join(args.out, "resolved.toml")
    resolve_config(hec, args.env, args.algo, args.config, _kwargs(args.env_kwargs), args.max_steps,
                   os.path.join(args.out, "config.toml"), resolved)
    common = ["--algo", args.algo, "--config", resolved]
    say(f"starting hec memory-server and hec learner for {args.env} ({args.algo}; logs in {args.out})")
    with local_servers(hec, common, args.out, learner_args=["--out", args.out]) as (mem, par):
        episodes = os.path.join(args.out, "episodes.jsonl")
        say(f"memory server on {mem}, learner on {par}: {args.actors} actors, {args.episodes} episodes each")
        progress = None if args.quiet else TrainProgress(episodes, args.actors * args.episodes, interval=args.progress_s)
        actors = []
        try:
            for i in range(args.actors):
                cmd = [sys.executable, "-m", "hec_gym.cli", "actor", "--env", args.env, "--config", resolved,
                       "--memory", mem, "--params", par, "--id", str(i + 1), "--episodes", str(args.episodes),
                       "--episodes-jsonl", episodes]
                if args.env_kwargs:
                    cmd += ["--env-kwargs", args.env_kwargs]
                actors.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True))
            failed = 0
            for a in actors:
                while True:
                    try:
                        out, _ = a.communicate(timeout=0.5 if progress else None)
                        break
                    except subprocess.TimeoutExpired:
                        progress.tick()
                failed += a.returncode != 0
                sys.stdout.write(out)
                sys.stdout.flush()
            if progress:
                progress.finish(f"{failed} of {args.actors} actors failed" if failed else "done")
            return 1 if failed else 0
        finally:
            _stop(actors)


def _stop(procs) -> None:
    """SIGTERM, newest first, then SIGKILL after 30 s."""
    for p in reversed(procs):
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()


@contextlib.contextmanager
def local_servers(hec: str, common: list, log_dir: str, learner_args: list = ()):
    """``hec memory-server`` and ``hec learner`` on free loopback ports, each started with
    ``common`` (the algorithm and configuration flags) and logging into ``log_dir``; yields
    ``(memory, params)`` addresses once both serve, and stops both on exit."""
    mem, par = f"127.0.0.1:{_free_port()}", f"127.0.0.1:{_free_port()}"
    logs = {n: open(os.path.join(log_dir, f"{n}.log"), "w") for n in ("memory", "learner")}
    procs = []
    try:
        memory = subprocess.Popen([hec, "memory-server", "--listen", mem, *common], stderr=logs["memory"], stdout=logs["memory"])
        procs.append(memory)
        _wait_health(hec, mem, memory)
        learner = subprocess.Popen(
            [hec, "learner", "--memory", f"http://{mem}", "--listen", par, *learner_args, *common],
            stderr=logs["learner"],
            stdout=logs["learner"],
        )
        procs.append(learner)
        _wait_health(hec, par, learner)
        yield mem, par
    finally:
        _stop(procs)
        for f in logs.values():
            f.close()


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hec-gym", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("spec", help="print the [env] section hec memory-server and hec learner take")
    s.add_argument("env", help="a Gymnasium id (CartPole-v1, hec/AntUMaze-v0, ...)")
    s.add_argument("--env-kwargs", help="JSON object passed to gymnasium.make")
    s.add_argument("--max-steps", type=int, help="step cap when the environment has none")
    s.set_defaults(func=cmd_spec)

    m = sub.add_parser("layout", help="print a maze environment's layout as JSON")
    m.add_argument("env")
    m.add_argument("--env-kwargs", help="JSON object passed to gymnasium.make")
    m.set_defaults(func=cmd_layout)

    r = sub.add_parser("random", help="scores of a uniformly random policy (JSON)")
    r.add_argument("env")
    r.add_argument("--env-kwargs", help="JSON object passed to gymnasium.make")
    r.add_argument("--games", type=int, default=3, help="games (episodes; for Atari whole games over every life)")
    r.add_argument("--seed", type=int, default=0)
    r.set_defaults(func=cmd_random)

    a = sub.add_parser("actor", help="run one actor process")
    a.add_argument("--env", required=True)
    a.add_argument("--config", required=True, help="the resolved configuration (`hec config` prints it)")
    a.add_argument("--resolve", action="store_true", help="--config is as written: resolve it with `hec config` first")
    a.add_argument("--hec", help="the hec binary for --resolve (default: hec on PATH)")
    a.add_argument("--memory", type=address, default="127.0.0.1:50051",
                   help=f"the memory server: {ADDRESS_FORMS} (TLS, with --tls-ca)")
    a.add_argument("--params", type=params_address, default="127.0.0.1:50052",
                   help="the learner, in the same forms, or shm: over shared memory")
    a.add_argument("--transport", choices=["grpc", "shm"], default="grpc",
                   help="chunks over gRPC to --memory, or over iceoryx2 shared memory on this host (extra shm)")
    a.add_argument("--shm-namespace", default="default", help="the servers' --shm-namespace")
    a.add_argument("--id", type=int, help="actor id: the top 24 bits of its trajectory ids (default: handed out by the memory server)")
    a.add_argument("--episodes", type=int, help="episodes to run (default 100 unless --steps is given)")
    a.add_argument("--steps", type=int, help="stop after this many environment steps, all copies together (running episodes are cut)")
    a.add_argument("--num-envs", type=int, default=1, help="copies of the environment this process steps at once (Gymnasium's vector API)")
    a.add_argument("--seed", type=int)
    a.add_argument("--token-file", help="bearer token (or HEC_TOKEN_FILE)")
    a.add_argument("--tls-ca", help="PEM certificate of the CA to trust: the servers speak TLS (or HEC_TLS_CA)")
    a.add_argument("--tls-domain", help="the name the servers' certificates must carry (or HEC_TLS_DOMAIN)")
    a.add_argument("--env-kwargs")
    a.add_argument("--episodes-jsonl", help="append one JSON line per finished episode here")
    a.add_argument("--trace-dims", help="observation indices to record with the option (e.g. 0,1)")
    a.add_argument("--trace-last", type=int, default=0, help="record the final N episodes")
    a.add_argument("--trace-out", help="where the trace goes (JSON)")
    a.add_argument("--wait-params-s", type=float, default=0.0, help="wait this long for parameters first")
    a.add_argument("--learning-starts", type=int, help="random actions for this many steps (default: the config's)")
    a.set_defaults(func=cmd_actor)

    q = sub.add_parser("query", help="memory contents")
    q.add_argument("what", choices=["stats", "topk", "list", "trajectory", "nearest"])
    q.add_argument("--memory", type=address, default="127.0.0.1:50051",
                   help=f"the memory server: {ADDRESS_FORMS} (TLS, with --tls-ca)")
    q.add_argument("--token-file", help="a read or write token (or HEC_TOKEN_FILE)")
    q.add_argument("--tls-ca", help="PEM certificate of the CA to trust (or HEC_TLS_CA)")
    q.add_argument("--tls-domain", help="the name the server's certificate must carry (or HEC_TLS_DOMAIN)")
    q.add_argument("--k", type=int, default=5)
    q.add_argument("--id", type=int)
    q.add_argument("--obs")
    q.add_argument("--option", type=int)
    q.add_argument("--min-reward", type=float)
    q.add_argument("--recent", type=int)
    q.set_defaults(func=cmd_query)

    c = sub.add_parser("configure", help="write the resolved configuration of hec on an environment")
    c.add_argument("env")
    c.add_argument("--out", required=True, help="the resolved TOML to write")
    c.add_argument("--algo", default="optionem")
    c.add_argument("--config", help="TOML over the algorithm's defaults (no [env] section)")
    c.add_argument("--hec", help="the hec binary (default: hec on PATH)")
    c.add_argument("--env-kwargs")
    c.add_argument("--max-steps", type=int)
    c.set_defaults(func=cmd_configure)

    t = sub.add_parser("train", help="memory server, learner and actors on this machine")
    t.add_argument("env")
    t.add_argument("--algo", default="optionem")
    t.add_argument("--config", help="TOML over the algorithm's defaults (no [env] section)")
    t.add_argument("--actors", type=int, default=2)
    t.add_argument("--episodes", type=int, default=100, help="episodes per actor")
    t.add_argument("--hec", help="the hec binary (default: hec on PATH)")
    t.add_argument("--out", default="runs/gym")
    t.add_argument("--env-kwargs")
    t.add_argument("--max-steps", type=int)
    t.add_argument("-q", "--quiet", "--no-progress", dest="quiet", action="store_true",
                   help="no progress lines on stderr (the actors' JSON summaries on stdout stay)")
    t.add_argument("--progress-s", type=float, default=5.0,
                   help="seconds between progress lines on stderr: episodes, steps/s, mean return of the last 10")
    t.set_defaults(func=cmd_train)
    return p


def main(argv=None) -> int:
    logging.basicConfig(level=os.environ.get("HEC_GYM_LOG", "WARNING"), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    args = parser().parse_args(argv)
    import grpc

    try:
        return args.func(args)
    except (ValueError, RuntimeError) as e:
        print(f"hec-gym: {e}", file=sys.stderr)
        return 2
    except grpc.RpcError as e:
        print(f"hec-gym: {e.code().name}: {e.details()}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
