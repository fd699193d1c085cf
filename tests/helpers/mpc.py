"""Helpers shared by the MPC tests (no tests here): synthetic courses and a plant loop.

``make_course`` uses ``models.course.Course.from_local`` when that module exists and a small
stand-in with the same attributes otherwise (the stand-in is test-only, not a package class).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from agv_mpc.models.dynamics import vehicle_model
from agv_mpc.models.interfaces import Observation
from agv_mpc.models.units import wrap_angle


class _StandInCourse:
    """The subset of models.course.Course that the MPC and the speed profile read."""

    def __init__(self, waypoints_ne, half_width_m, speed_limit_mps, name="synthetic"):
        self.name = name
        self.waypoints_ne_m = np.asarray(waypoints_ne, dtype=float)
        nseg = len(self.waypoints_ne_m) - 1
        self.half_width_m = np.broadcast_to(np.asarray(half_width_m, float), (nseg,)).copy()
        self.speed_limit_mps = np.broadcast_to(np.asarray(speed_limit_mps, float), (nseg,)).copy()
        d = np.diff(self.waypoints_ne_m, axis=0)
        self.segment_length_m = np.hypot(d[:, 0], d[:, 1])
        self.s_m = np.concatenate([[0.0], np.cumsum(self.segment_length_m)])
        self.total_length_m = float(self.s_m[-1])
        self._heads = np.arctan2(d[:, 1], d[:, 0])

    def turn_angle_rad(self, i: int) -> float:
        if i <= 0 or i >= len(self.waypoints_ne_m) - 1:
            return 0.0
        a = self._heads[i] - self._heads[i - 1]
        return abs(wrap_angle(a))

    def corridor_margin_m(self, n, e, hint=None):
        p = np.array([n, e])
        best = -np.inf
        for i in range(len(self.half_width_m)):
            a, b = self.waypoints_ne_m[i], self.waypoints_ne_m[i + 1]
            d = b - a
            f = np.clip((p - a) @ d / (d @ d), 0, 1)
            best = max(best, self.half_width_m[i] - np.linalg.norm(p - (a + f * d)))
        return float(best)


def make_course(waypoints_ne, half_width_m, speed_limit_mps, name="synthetic"):
    wps = np.asarray(waypoints_ne, dtype=float)
    nseg = len(wps) - 1
    hw = np.broadcast_to(np.asarray(half_width_m, float), (nseg,)).copy()
    sl = np.broadcast_to(np.asarray(speed_limit_mps, float), (nseg,)).copy()
    try:
        from agv_mpc.models.course import Course
    except ImportError:
        return _StandInCourse(wps, hw, sl, name)
    return Course.from_local(wps, hw, sl, name)


def straight_course(length=400.0, half_width=4.0, limit=15.0):
    return make_course([[0.0, 0.0], [length, 0.0]], half_width, limit, "straight")


def curved_course(half_width=4.0, limit=15.0):
    """North 150 m, a 60 deg right kink, 150 m, a 90 deg left turn, 150 m."""
    p0 = np.array([0.0, 0.0])
    p1 = p0 + 150 * np.array([1.0, 0.0])
    h = math.radians(60)
    p2 = p1 + 150 * np.array([math.cos(h), math.sin(h)])
    h2 = h - math.radians(90)
    p3 = p2 + 150 * np.array([math.cos(h2), math.sin(h2)])
    return make_course([p0, p1, p2, p3], half_width, limit, "curved")


def state_observation(t, x) -> Observation:
    return Observation(time_s=float(t), x_north_m=float(x[0]), y_east_m=float(x[1]),
                       heading_rad=wrap_angle(float(x[2])),
                       speed_mps=float(x[3]), lateral_velocity_mps=float(x[4]),
                       yaw_rate_radps=float(x[5]), steer_rad=float(x[6]), pedal=float(x[7]))


def run_closed_loop(ctrl, course, params, x0, t_end, dt=0.05, delay_steps=0, on_step=None):
    """The plant loop of the tests: rk4_blended at dt, state feedback delayed by whole steps.
    Returns (times, states (T+1, 8), commands (T, 2), diagnostics list)."""
    rk4 = vehicle_model().rk4_blended
    p = params.vector()
    ctrl.reset(course)
    x = np.array(x0, dtype=float)
    hist = [x.copy()]
    ts, xs, us, diags = [0.0], [x.copy()], [], []
    t = 0.0
    n = int(round(t_end / dt))
    for k in range(n):
        xm = hist[max(0, len(hist) - 1 - delay_steps)]
        obs = state_observation(t, xm)
        cmd, diag = ctrl.step(obs)
        if on_step is not None:
            on_step(k, t, x, cmd, diag)
        u = np.array([cmd.steer_rad, cmd.pedal])
        x = np.asarray(rk4(x, u, p, dt)).ravel()
        t += dt
        hist.append(x.copy())
        ts.append(t); xs.append(x.copy()); us.append(u); diags.append(diag)
        if diag.finished:
            break
    return np.array(ts), np.array(xs), np.array(us), diags


def closed_loop_commands(ctrl, params, steps: int) -> list[tuple[float, float, str]]:
    """(steer, pedal, step source) of ``steps`` closed-loop steps on Riverside from rest,
    the plant the model's RK4 (no delay): two controllers compared command by command."""
    from agv_mpc.models.course import load_course
    rk4 = vehicle_model().rk4_blended
    p = params.vector()
    course = load_course("riverside")
    ctrl.reset(course)
    wp = course.waypoints_ne_m
    x = np.array([wp[0][0], wp[0][1], math.atan2(wp[1][1] - wp[0][1], wp[1][0] - wp[0][0]),
                  0.0, 0.0, 0.0, 0.0, 0.0])
    cmds = []
    for k in range(steps):
        obs = Observation(time_s=0.05 * k, x_north_m=x[0], y_east_m=x[1], heading_rad=x[2],
                          speed_mps=x[3], lateral_velocity_mps=x[4], yaw_rate_radps=x[5],
                          steer_rad=x[6], pedal=x[7])
        cmd, _ = ctrl.step(obs)
        cmds.append((cmd.steer_rad, cmd.pedal, ctrl.last_result.source))
        x = np.asarray(rk4(x, [cmd.steer_rad, cmd.pedal], p, 0.05)).ravel()
    return cmds


SMALL_HORIZON_STAGES = 6     # the C-build tests' horizon: short to compile, non-uniform like the default's


def small_mpc_config(tmp: Path) -> Path:
    """The default MPC config with N = 6 stages, the last 3 long (a non-uniform horizon like
    the default's), written to ``tmp/mpc_small.toml``; the QP solver stays the default's."""
    import re

    from agv_mpc.mpc.config import DEFAULT_CONFIG
    text = DEFAULT_CONFIG.read_text()
    new, n = re.subn(r"^horizon_stages = \d+", f"horizon_stages = {SMALL_HORIZON_STAGES}", text,
                     flags=re.M)
    assert n == 1
    new, n = re.subn(r"^long_stages = \d+", "long_stages = 3", new, flags=re.M)
    assert n == 1
    path = tmp / "mpc_small.toml"
    path.write_text(new)
    return path


def build_concurrently(code: str, cache_dir: Path, n: int = 2) -> list[str]:
    """Run ``python -c code`` in ``n`` processes at once against one (empty) JIT cache, as
    ``agv bench --jobs 2`` does; their stdouts (each must exit 0)."""
    import os
    import subprocess
    import sys
    env = {**os.environ, "AGV_MPC_JIT_CACHE": str(cache_dir)}
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(n)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-2000:] for o in outs]
    return [o[0] for o in outs]


def assert_one_cached_object(cache_dir: Path, outs: list[str], is_object) -> None:
    """After ``build_concurrently``: every process computed the same result, the cache holds
    exactly one object for the hash (``is_object(file name)``) and no build folder is left."""
    assert all(o == outs[0] for o in outs), outs
    files = [f.name for f in cache_dir.iterdir()]
    assert len([f for f in files if is_object(f)]) == 1, files
    assert not [f for f in files if f.startswith(".build-")], files
