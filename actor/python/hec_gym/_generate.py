"""Generates ``hec_gym/proto`` from the repository's ``proto/hec.proto`` with grpcio-tools.

``python -m hec_gym._generate`` rewrites the checked-in files; ``--check`` regenerates them in a
temporary directory and exits 1, naming the file, when the checked-in code does not match the
proto (tests/test_generated.py runs the same check).
"""

from __future__ import annotations

import argparse
import difflib
import os
import sys
import tempfile

PACKAGE_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "proto")
#: The proto of the repository this package sits in (actor/python/hec_gym -> repo root).
DEFAULT_PROTO = os.path.normpath(
    os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "..", "proto", "hec.proto")
)
FILES = ("hec_pb2.py", "hec_pb2_grpc.py")


def generate(proto: str, out_dir: str) -> None:
    """Runs protoc (from grpcio-tools) on ``proto``, writing the two modules into ``out_dir``."""
    from grpc_tools import protoc  # dev dependency only

    include = os.path.dirname(proto)
    well_known = os.path.join(os.path.dirname(protoc.__file__), "_proto")
    rc = protoc.main(
        [
            "protoc",
            f"-I{include}",
            f"-I{well_known}",
            f"--python_out={out_dir}",
            f"--grpc_python_out={out_dir}",
            os.path.basename(proto),
        ]
    )
    if rc != 0:
        raise RuntimeError(f"protoc failed on {proto} (exit {rc})")
    # The generated stubs import their messages as a top-level module; inside a package the
    # import must be relative.
    grpc_path = os.path.join(out_dir, "hec_pb2_grpc.py")
    with open(grpc_path, encoding="utf-8") as f:
        text = f.read()
    fixed = text.replace("import hec_pb2 as hec__pb2", "from . import hec_pb2 as hec__pb2")
    if fixed == text:
        raise RuntimeError("the generated stubs no longer import hec_pb2 the expected way")
    with open(grpc_path, "w", encoding="utf-8") as f:
        f.write(fixed)


def differences(proto: str = DEFAULT_PROTO, package_dir: str = PACKAGE_DIR) -> list[str]:
    """Unified diffs between freshly generated code and the checked-in files (empty: equal)."""
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        generate(proto, tmp)
        for name in FILES:
            with open(os.path.join(tmp, name), encoding="utf-8") as f:
                fresh = f.read()
            path = os.path.join(package_dir, name)
            try:
                with open(path, encoding="utf-8") as f:
                    current = f.read()
            except FileNotFoundError:
                current = ""
            if fresh != current:
                diff = difflib.unified_diff(
                    current.splitlines(keepends=True),
                    fresh.splitlines(keepends=True),
                    fromfile=f"checked-in {name}",
                    tofile=f"generated from {proto}",
                    n=1,
                )
                out.append("".join(list(diff)[:40]))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hec_gym._generate", description=__doc__)
    p.add_argument("--proto", default=DEFAULT_PROTO, help="the hec.proto to generate from")
    p.add_argument("--check", action="store_true", help="only compare; exit 1 on a difference")
    args = p.parse_args(argv)
    if not os.path.exists(args.proto):
        print(f"no proto at {args.proto} (pass --proto)", file=sys.stderr)
        return 2
    if args.check:
        diffs = differences(args.proto)
        for d in diffs:
            print(d, file=sys.stderr)
        if diffs:
            print("hec_gym/proto is stale: run python -m hec_gym._generate", file=sys.stderr)
            return 1
        print("hec_gym/proto matches", args.proto)
        return 0
    generate(args.proto, PACKAGE_DIR)
    print("wrote", ", ".join(os.path.join(PACKAGE_DIR, n) for n in FILES))
    return 0


if __name__ == "__main__":
    sys.exit(main())
