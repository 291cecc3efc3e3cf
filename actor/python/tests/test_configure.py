"""`hec-gym configure` and `hec-gym actor --resolve`: the configuration the compose gym profile
and the Kubernetes gym actors read, made with the hec binary (HEC_BIN, else the workspace's
debug or release build)."""

import pathlib


import pytest

from hec_gym import cli

from conftest import hec_binary

tomllib = cli.tomllib

ROOT = pathlib.Path(__file__).resolve().parents[3]


def test_configure_writes_the_resolved_configuration_of_the_environment(tmp_path):
    out = tmp_path / "gym" / "hec.toml"
    base = ROOT / "deploy/k8s/base/hec.toml"
    rc = cli.main(["configure", "CartPole-v1", "--config", str(base), "--out", str(out), "--hec", hec_binary()])
    assert rc == 0
    cfg = tomllib.loads(out.read_text())
    assert cfg["env"]["name"] == "gym:CartPole-v1"
    assert cfg["env"]["gym"]["obs_dim"] == 4
    assert cfg["algo"]["name"] == "optionem"
    assert not out.with_name("hec.toml.part").exists(), "written whole, then renamed"
    # A configuration with its own [env] is refused, and nothing is written.
    own = tmp_path / "own.toml"
    own.write_text('[env]\nname = "four-rooms"\n')
    again = tmp_path / "again.toml"
    with pytest.raises(SystemExit, match=r"\[env\] section"):
        cli.main(["configure", "CartPole-v1", "--config", str(own), "--out", str(again), "--hec", hec_binary()])
    assert not again.exists()


def test_resolve_reads_a_configuration_as_written(tmp_path):
    written = tmp_path / "hec.toml"
    written.write_text("seed = 7\n")
    cfg = cli.load_config(str(written), resolve=True, hec=hec_binary())
    assert cfg["seed"] == 7 and cfg["env"]["name"] == "four-rooms" and "algo" in cfg
    bad = tmp_path / "bad.toml"
    bad.write_text("seed = 'x'\n")
    with pytest.raises(SystemExit, match="hec config refused"):
        cli.load_config(str(bad), resolve=True, hec=hec_binary())
