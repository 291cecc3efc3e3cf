#!/usr/bin/env python3
"""Checks, offline, that deploy/Dockerfile's builder can build the workspace: its `FROM rust:X.Y`
toolchain must be at least the workspace's rust-version (Cargo.toml), which must be at least
the rust-version of every dependency in Cargo.lock (from `cargo metadata --locked --offline`,
which reads manifests and builds nothing; it needs the locked crates in the local cargo
registry, as after any build or `cargo fetch --locked`).

Usage: deploy/check_toolchain.py [--self-test]
Without arguments it runs the check and then the self-test; with --self-test only the latter.
The self-test applies the same check to the Dockerfile with its builder rewritten to
rust:1.85-slim-bookworm, and to a dependency wanting a newer Rust than the workspace's: both
must fail, or the checker is broken. Exits 1 with every problem listed."""
import platform
import json, pathlib, re, subprocess, sys
try:
    import tomllib
except ImportError:  # Python < 3.11
    tomllib = None

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOCKERFILE = ROOT / "deploy/Dockerfile"
FROM_RUST = re.compile(r"^\s*FROM\s+(?:--\S+\s+)*(?:[\w.\-/:]*/)?rust:(\d+)\.(\d+)(?:\.(\d+))?\S*",
                       re.IGNORECASE | re.MULTILINE)


def version(text):
    """'1.89' or '1.89.1' as a comparable tuple (missing parts are 0)."""
    parts = [int(p) for p in text.strip().split(".")]
    if not 1 <= len(parts) <= 3:
        raise ValueError(f"not a Rust version: {text!r}")
    return tuple(parts + [0] * (3 - len(parts)))


def show(v):
    return ".".join(map(str, v))


def builder_toolchain(dockerfile_text):
    """The Rust version of the first `FROM rust:…` line, or None."""
    m = FROM_RUST.search(dockerfile_text)
    if not m:
        return None
    return tuple(int(g or 0) for g in m.groups())


def workspace_rust_version():
    text = (ROOT / "Cargo.toml").read_text()
    if tomllib:
        cargo = tomllib.loads(text)
        rv = cargo.get("workspace", {}).get("package", {}).get("rust-version")
        if rv is None:
            rv = cargo.get("package", {}).get("rust-version")
    else:
        m = re.search(r'^rust-version\s*=\s*"([^"]+)"', text, re.M)
        rv = m[1] if m else None
    return version(rv) if isinstance(rv, str) else None


def locked_dependencies():
    """(name, version, rust_version) of every locked non-workspace package, or an error."""
    # The image is a Linux build: only the packages a Linux target links (the Windows-only
    # crates in the lock file are never downloaded by a Linux build, so --offline lacks them).
    triple = f"{platform.machine()}-unknown-linux-gnu"
    try:
        out = subprocess.run(["cargo", "metadata", "--format-version", "1", "--locked", "--offline",
                              "--filter-platform", triple],
                             cwd=ROOT, capture_output=True, text=True, timeout=600)
    except (OSError, subprocess.TimeoutExpired) as e:
        return None, f"cargo metadata could not run: {e}"
    if out.returncode != 0:
        tail = " / ".join(l.strip() for l in out.stderr.strip().splitlines()[:5] if l.strip())
        return None, ("cargo metadata --locked --offline failed (it needs the locked crates in "
                      f"the local registry, as after a build or `cargo fetch --locked`): {tail}")
    meta = json.loads(out.stdout)
    members = set(meta.get("workspace_members", []))
    deps = [(p["name"], p["version"], p.get("rust_version"))
            for p in meta["packages"] if p["id"] not in members]
    return deps, None


def check(dockerfile_text, workspace, deps):
    """Every problem of the chain Dockerfile toolchain >= workspace >= each dependency."""
    problems = []
    builder = builder_toolchain(dockerfile_text)
    if builder is None:
        problems.append("deploy/Dockerfile: no `FROM rust:X.Y…` builder stage")
    if workspace is None:
        problems.append("Cargo.toml: no rust-version in [workspace.package] or [package]")
    if builder and workspace and builder < workspace:
        problems.append(f"deploy/Dockerfile builds with Rust {show(builder)}, older than the "
                        f"workspace's rust-version {show(workspace)}")
    for name, ver, rv in deps:
        if rv is None:
            continue
        need = version(rv)
        if workspace and need > workspace:
            problems.append(f"{name} {ver} needs Rust {rv}, newer than the workspace's "
                            f"rust-version {show(workspace)}")
        if builder and need > builder:
            problems.append(f"{name} {ver} needs Rust {rv}, newer than the Dockerfile's "
                            f"{show(builder)}")
    return problems


def self_test(dockerfile_text, workspace, deps):
    """Errors of the checker itself: cases that must fail but pass."""
    errors = []
    if builder_toolchain(dockerfile_text) is None:
        return ["self-test: the Dockerfile has no FROM rust: line to rewrite"]
    old = FROM_RUST.sub(lambda m: m.group(0)[:m.start(1) - m.start(0)] + "1.85-slim-bookworm",
                        dockerfile_text, count=1)
    if builder_toolchain(old) != (1, 85, 0):
        errors.append("self-test: rewriting the FROM line to rust:1.85-slim-bookworm failed")
    elif not check(old, workspace, deps):
        errors.append("self-test: a Dockerfile FROM rust:1.85-slim-bookworm passed the check "
                      f"against rust-version {show(workspace) if workspace else '?'}")
    if workspace:
        newer = f"{workspace[0]}.{workspace[1] + 1}"
        if not check(dockerfile_text, workspace, [("self-test-crate", "0.0.0", newer)]):
            errors.append(f"self-test: a dependency needing Rust {newer} passed the check")
    return errors


def main(argv):
    only_self_test = "--self-test" in argv
    text = DOCKERFILE.read_text()
    workspace = workspace_rust_version()
    problems = []
    deps = []
    if not only_self_test:
        deps, err = locked_dependencies()
        if err:
            problems.append(err)
            deps = []
        problems += check(text, workspace, deps)
    problems += self_test(text, workspace, deps)
    builder = builder_toolchain(text)
    for p in problems:
        print("error:", p)
    newest = max((version(rv) for _, _, rv in deps if rv), default=None)
    print(f"Dockerfile Rust {show(builder) if builder else '?'}, workspace rust-version "
          f"{show(workspace) if workspace else '?'}, {len(deps)} locked dependencies (newest "
          f"rust-version {show(newest) if newest else '-'}), "
          f"{'self-test only, ' if only_self_test else ''}{len(problems)} problems")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
