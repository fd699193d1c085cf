"""The one strict config reader (models/tomlconfig.py) and the tomli-w writers.

Faults guarded against: a config key silently ignored or defaulted, a wrong type coerced, a
NaN or out-of-range value accepted, an error that does not name the file and the key, and
written TOML (the HIL's ``hil-drive.toml``) that does not read back.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated

import pytest

from agv_mpc.heuristics.config import ConfigError, dump_pd_config, load_pd_config
from agv_mpc.heuristics.pure_pursuit import load_pure_pursuit_config
from agv_mpc.heuristics.stanley import load_stanley_config
from agv_mpc.hw.config import ConfigError as DriveConfigError
from agv_mpc.hw.config import config_from_dict as drive_from_dict
from agv_mpc.hw.config import dump_config, load_config
from agv_mpc.models.params import ParamsError, load_vehicle
from agv_mpc.models.tomlconfig import (
    NonNegative,
    Positive,
    Range,
    dump_toml,
    read_dataclass,
    read_toml,
    replace_checked,
)
from agv_mpc.mpc.config import MPCConfigError, load_mpc_config


class Bad(ValueError):
    pass


@dataclass(frozen=True)
class Inner:
    port: int = 1
    opts: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Toy:
    name: str
    gain: Positive
    share: Annotated[float, Range(gt=0, le=1)]
    count: int
    on: bool
    limit: Annotated[float, Range(gt=0)] | None
    margin: NonNegative = 0.0


def _toy(**over):
    d = {"name": "t", "gain": 2, "share": 0.5, "count": 3, "on": True, "limit": "none"}
    d.update(over)
    return d


def test_reader_types_and_converts():
    t = read_dataclass(Toy, {"a": _toy()}, "toy.toml", Bad)
    assert t == Toy("t", 2.0, 0.5, 3, True, None, 0.0)
    assert isinstance(t.gain, float)                      # an int where a float is wanted
    assert read_dataclass(Toy, _toy(limit=4), "toy.toml", Bad).limit == 4.0


@pytest.mark.parametrize("over, msg", [
    ({"gian": 1.0}, r"toy.toml: unknown key\(s\) gian"),
    ({"gain": float("nan")}, "toy.toml: gain must be finite"),
    ({"gain": float("inf")}, "toy.toml: gain must be finite"),
    ({"gain": -1}, "toy.toml: gain must be > 0, got -1.0"),
    ({"gain": "2"}, "toy.toml: gain must be a number, got '2'"),
    ({"gain": True}, "toy.toml: gain must be a number"),
    ({"share": 1.5}, r"toy.toml: share must be in \(0, 1\], got 1.5"),
    ({"count": 3.0}, "toy.toml: count must be an integer"),
    ({"on": 1}, "toy.toml: on must be true or false"),
    ({"name": 3}, "toy.toml: name must be a string"),
    ({"limit": -2.0}, "toy.toml: limit must be > 0"),
    ({"limit": "never"}, "toy.toml: limit must be a number or 'none'"),
    ({"margin": -0.1}, "toy.toml: margin must be >= 0"),
])
def test_reader_errors_name_file_and_key(over, msg):
    with pytest.raises(Bad, match=msg):
        read_dataclass(Toy, _toy(**over), "toy.toml", Bad)


def test_missing_key_and_duplicate_key_are_errors():
    d = _toy()
    del d["count"]
    with pytest.raises(Bad, match=r"toy.toml: missing key\(s\) count"):
        read_dataclass(Toy, d, "toy.toml", Bad)
    # a field with a default may be left out ...
    assert read_dataclass(Toy, _toy(), "toy.toml", Bad).margin == 0.0
    # ... but one key in two sections is refused, not merged
    with pytest.raises(Bad, match="duplicate key 'gain'"):
        read_dataclass(Toy, {"a": _toy(), "b": {"gain": 3.0}}, "toy.toml", Bad)


@dataclass(frozen=True)
class Outer:
    inner: Inner = field(default_factory=Inner)
    label: str | None = None


def test_sectioned_reader_names_the_section():
    o = read_dataclass(Outer, {"inner": {"port": 5, "opts": {"a": 1}}}, "d.toml", Bad,
                       flatten=False)
    assert o == Outer(Inner(5, {"a": 1}))
    with pytest.raises(Bad, match=r"d.toml: unknown key\(s\) in \[inner\]: prot"):
        read_dataclass(Outer, {"inner": {"prot": 5}}, "d.toml", Bad, flatten=False)
    with pytest.raises(Bad, match=r"d.toml: \[inner\] port must be an integer"):
        read_dataclass(Outer, {"inner": {"port": "5"}}, "d.toml", Bad, flatten=False)
    with pytest.raises(Bad, match=r"d.toml: \[inner\] must be a table"):
        read_dataclass(Outer, {"inner": 5}, "d.toml", Bad, flatten=False)


def test_replace_is_read_again():
    t = read_dataclass(Toy, _toy(), "toy.toml", Bad)
    assert replace_checked(t, Bad, gain=3).gain == 3.0
    with pytest.raises(Bad, match="gain must be > 0"):
        replace_checked(t, Bad, gain=0.0)
    with pytest.raises(Bad, match=r"unknown key\(s\) gian"):
        replace_checked(t, Bad, gian=1.0)


def test_read_toml_errors(tmp_path):
    with pytest.raises(Bad, match="not found"):
        read_toml(tmp_path / "nope.toml", Bad)
    p = tmp_path / "bad.toml"
    p.write_text("a = = 1\n")
    with pytest.raises(Bad, match="bad.toml: not valid TOML"):
        read_toml(p, Bad)



@pytest.mark.parametrize("loader, err", [
    (load_vehicle, ParamsError), (load_pd_config, ConfigError), (load_mpc_config, MPCConfigError),
    (load_stanley_config, ConfigError), (load_pure_pursuit_config, ConfigError),
    (load_config, DriveConfigError),
])
def test_every_loader_reads_the_file_through_read_toml(tmp_path, loader, err):
    """Fault caught: a loader with its own copy of the file reading (the drive config's
    ``load_config`` had one, without the directory case: ``agv drive --config somedir``
    escaped as IsADirectoryError). Bad TOML and a directory are errors naming the path."""
    bad = tmp_path / "bad.toml"
    bad.write_text("a = = 1\n")
    with pytest.raises(err, match="bad.toml: not valid TOML"):
        loader(bad)
    with pytest.raises(err, match="is a directory, not a TOML file"):
        loader(tmp_path)


# ---------------------------------------------------------------- every config, one reader
@pytest.mark.parametrize("loader, err, key", [
    (load_vehicle, ParamsError, "mass_kg"),
    (load_pd_config, ConfigError, "kpv"),
    (load_mpc_config, MPCConfigError, "w_lateral"),
    (load_stanley_config, ConfigError, "k_soft_mps"),
    (load_pure_pursuit_config, ConfigError, "lookahead_max_m"),
])
def test_every_config_rejects_nan_and_names_file_and_key(tmp_path, loader, err, key):
    """One reader for every TOML: a NaN (TOML ``nan``) anywhere is an error naming the file
    and the key, for the vehicle, PD, MPC, Stanley and pure-pursuit files alike."""
    cfg = loader()
    d = {f: getattr(cfg, f) for f in cfg.__dataclass_fields__}
    d = {k: ("none" if v is None else v) for k, v in d.items()}
    d[key] = float("nan")
    p = tmp_path / "c.toml"
    p.write_text(dump_toml(d))
    with pytest.raises(err, match=rf"c.toml: {key} must be finite"):
        loader(p)


def test_pd_dump_round_trips_through_tomli_w(tmp_path):
    cfg = load_pd_config("pd-code").replace(name='quoted "pd"\twith a tab')
    p = tmp_path / "pd.toml"
    p.write_text(dump_pd_config(cfg))
    assert load_pd_config(p) == cfg
    assert cfg.lat_accel_override_g is not None
    assert load_pd_config(p).lat_accel_override_g == pytest.approx(0.3)


def _hil_drive_data(out_dir) -> dict:
    """What ``agv hil`` puts in ``hil-drive.toml`` (cli/hil.py), plus a tab in [daq.options]."""
    return {
        "course": {"name": "riverside"}, "controller": {"name": "pd"},
        "gps": {"url": str(out_dir / "gps"), "baud": 38400, "raw_log": True},
        "daq": {"driver": "socket", "steer_range_policy": "narrow",
                "options": {"port": 5599, "key_file": 'keys/a\tb "hi" c\\d.key'}},
        "safety": {"gps_timeout_s": 0.5},
        "run": {"auto_engage": True, "time_scale": 4.0, "exit_when_finished": True,
                "exit_when_stopped": True, "stopped_exit_s": 2.0, "log_dir": str(out_dir),
                "max_duration_s": 91.5},
    }


def test_hil_drive_toml_with_a_tab_in_daq_options_reloads(tmp_path):
    """The HIL writes its drive config and ``agv drive`` reads it back: a ``[daq.options]``
    value with a tab (and a quote, a backslash) must survive the round trip (the hand-written
    writer produced a literal tab in a basic string: not TOML). The driver's options are
    checked by name since issue 19, so the odd characters ride in the socket driver's key
    file path."""
    path = tmp_path / "hil-drive.toml"
    cfg = drive_from_dict(_hil_drive_data(tmp_path), str(path), tmp_path)
    path.write_text(dump_config(cfg))
    again = load_config(path)
    assert again.daq.options == {"port": 5599, "key_file": 'keys/a\tb "hi" c\\d.key'}
    assert again.to_dict() | {"source": ""} == cfg.to_dict() | {"source": ""}
    assert math.isclose(again.run.max_duration_s, 91.5)


def test_bench_config_is_strict(tmp_path, capsys):
    """``agv bench --config``: the benchmark TOML goes through the same reader; a typo'd key
    or a string where a number belongs is exit 2 naming the file and the key, before any run."""
    from agv_mpc.benchmarks.config import BenchConfigError, load_bench_config
    from agv_mpc.cli import bench as bench_cmd
    good = tmp_path / "bench.toml"
    good.write_text('wall_limit_s = 60\n[configs]\nmpc = "my-mpc.toml"\n')
    cfg = load_bench_config(good)
    assert cfg.wall_limit_s == 60.0 and cfg.configs == {"mpc": "my-mpc.toml"}
    bad = tmp_path / "typo.toml"
    bad.write_text("wall_limit = 60\n")
    with pytest.raises(BenchConfigError, match=r"typo.toml: unknown key\(s\) wall_limit"):
        load_bench_config(bad)
    bad.write_text('[configs]\nmpc = 3\n')
    with pytest.raises(BenchConfigError, match="typo.toml: configs.mpc must be a string"):
        load_bench_config(bad)
    bad.write_text('wall_limit_s = "long"\n')
    assert bench_cmd.main(["--course", "riverside", "--config", str(bad)]) == 2
    assert "typo.toml: wall_limit_s must be a number" in capsys.readouterr().err


def test_sectioned_reader_unknown_section():
    with pytest.raises(Bad, match=r"d.toml: unknown section\(s\) bogus \(known: inner\)"):
        read_dataclass(Outer, {"bogus": {}}, "d.toml", Bad, flatten=False)


@pytest.mark.parametrize("name", ["hil.toml", "truck.toml", "replay.toml"])
def test_drive_config_reads_the_same_through_the_one_reader(name):
    """The sectioned mode (``flatten=False``, nested dataclasses with defaults) reads the drive
    configuration: ``hw.config.config_from_dict`` is that call plus the drive file's own
    relations between values, for every shipped example."""
    import dataclasses
    import tomllib

    from helpers.paths import REPO_DIR

    from agv_mpc.hw.config import ConfigError as DriveError
    from agv_mpc.hw.config import DriveConfig
    path = REPO_DIR / "hw" / "configs" / name
    raw = tomllib.loads(path.read_text())
    want = drive_from_dict(raw, str(path), path.parent)
    got = read_dataclass(DriveConfig, raw, str(path), DriveError, flatten=False)
    assert dataclasses.replace(got, base_dir=want.base_dir, source=want.source) == want
    bad = {**raw, "safety": {**raw.get("safety", {}), "gps_timeout_s": float("nan")}}
    with pytest.raises(DriveError, match=rf"{name}: \[safety\] gps_timeout_s must be finite"):
        read_dataclass(DriveConfig, bad, str(path), DriveError, flatten=False)
