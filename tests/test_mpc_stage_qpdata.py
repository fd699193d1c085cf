"""The per-stage QP data (one stage Function mapped over the horizon, compiled) against the
flat SX graph of the same Gauss-Newton QP, and the compile cache's fall-back (issue 16)."""
from __future__ import annotations

import logging

import casadi as ca
import numpy as np
import pytest
from helpers.mpc import assert_one_cached_object, build_concurrently, curved_course, run_closed_loop

from agv_mpc.models.params import load_vehicle
from agv_mpc.mpc import jit
from agv_mpc.mpc.config import load_mpc_config
from agv_mpc.mpc.controller import MPCController
from agv_mpc.mpc.formulation import build_nlp, qpdata_function, stage_linearisation

PAR = load_vehicle()


def _dense(m) -> np.ndarray:
    return np.array(ca.densify(ca.DM(m)))


@pytest.fixture(scope="module")
def recorded():
    """Step inputs recorded on a closed loop through a curved course (default config)."""
    cfg = load_mpc_config().replace(feedback_delay_s=0.0)
    ctrl = MPCController(PAR, cfg, shadow=None)
    course = curved_course()
    windows = []

    def hook(k, t, x, cmd, diag):
        windows.append(ctrl._last_step_input.copy())
    run_closed_loop(ctrl, course, PAR, [0.0, 0.5, 0.05, 6.0, 0, 0, 0, 0], 3.0, on_step=hook)
    return ctrl, windows[5::6]


def test_per_stage_qp_data_equals_the_flat_graph_on_recorded_windows(recorded):
    """H, gradient, A and g of the QP from the mapped, compiled per-stage Jacobians agree with
    the flat SX graph (every RK4 Jacobian inlined) within 1e-8 on every recorded window."""
    ctrl, windows = recorded
    nlp = build_nlp(ctrl.horizon)
    L = ctrl.layout
    staged = qpdata_function(nlp, ctrl.cfg.hessian_regularisation, staged=True, compiled=True)
    flat = qpdata_function(nlp, ctrl.cfg.hessian_regularisation, staged=False)
    assert len(windows) >= 8
    worst = 0.0
    for X in windows:
        P, w = X[:L.npar], X[L.npar:L.npar + L.nw]
        a, b = staged(w, P), flat(w, P)
        for x, y in zip(a, b):
            x, y = _dense(x), _dense(y)
            scale = max(1.0, float(np.max(np.abs(y))))
            worst = max(worst, float(np.max(np.abs(x - y))) / scale)
        assert float(np.max(np.abs(_dense(a[2])))) > 0.5     # a real Jacobian, not zeros
    assert worst <= 1e-8, worst


def test_uncompiled_fallback_gives_the_same_stage_data(monkeypatch, caplog):
    """No C compiler: the stage Function is used as is (warned), with the same numbers."""
    fn = stage_linearisation(2)
    monkeypatch.setenv("CC", "/nonexistent/cc-for-agv-test")
    jit._warned.clear()
    with caplog.at_level(logging.WARNING, logger="agv_mpc.mpc.jit"):
        out = jit.compiled(fn)
    assert out is fn
    assert "no usable C compiler" in caplog.text
    monkeypatch.delenv("CC")
    comp = jit.compiled(fn)
    assert comp is not fn and comp.name() == fn.name()
    args = ([0.0, 0.3, 0.02, 7.0, 0.1, 0.05, 0.04, 0.1], [0.05, 0.2], PAR.vector(), 0.01, 0.1)
    for x, y in zip(fn(*args), comp(*args)):
        assert np.max(np.abs(_dense(x) - _dense(y))) <= 1e-12


def test_two_processes_building_the_same_object_at_once(tmp_path):
    """agv bench --jobs 2: two processes compile into one empty cache at the same time; both
    load a working object and the cache holds exactly one file for the hash."""
    code = ("import numpy as np; from agv_mpc.mpc import jit; "
            "from agv_mpc.mpc.formulation import stage_linearisation; "
            "f = jit.compiled(stage_linearisation(3)); assert f is not stage_linearisation(3); "
            "print(float(np.asarray(f([0,0,0,5,0,0,0,0],[0,0],[1]*27,0,0.2)[0])[3,0]))")
    assert_one_cached_object(tmp_path, build_concurrently(code, tmp_path),
                             lambda f: f.endswith(".so"))
