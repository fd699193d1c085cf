"""benchmarks/bench_hpipm_variants: every variant still applies to the shipped solver template
and compiles (the faults: a template change that silently drops a variant's lines, or a patch
that no longer compiles), and a bad flag exits 2 naming it."""
import re
import shutil
import subprocess

import pytest

from agv_mpc.benchmarks import bench_hpipm_variants as bv
from agv_mpc.mpc import hpipm_ocp

#: sizes of the default horizon's solver; only the C has to be well formed here
FILL = {"FNAME": "agv_hpipm_ocp_N20", "N": "20", "NX": "8", "NU": "2", "NSOFT": "7", "NSL": "4",
        "NQP": "4000", "NW": "284", "NGC": "313", "ITER_MAX": "50", "N2": "5",
        "SLACK_OF_ROW": "0, 0, 1, 1, 2, 2, 3", "TOL_STAT": "1e-6", "TOL_EQ": "1e-9",
        "TOL_INEQ": "1e-9", "TOL_COMP": "1e-7", "LQ_FACT": "0"}
SHIFT = [0.5] * 10 + [0.25] * 10


def _filled(src: str) -> str:
    for k, v in FILL.items():
        src = src.replace(f"@{k}@", v)
    assert not re.search(r"@[A-Z_]+@", src), "a template value was not filled in"
    return src


@pytest.mark.parametrize("variant", bv.VARIANTS, ids=lambda v: v.name)
def test_every_variant_patches_the_shipped_template_and_compiles(variant, tmp_path):
    src = hpipm_ocp.TEMPLATE.read_text()
    out = bv.patched_template(src, variant, SHIFT)
    if variant.name == "base":
        assert out == src
    else:
        assert out != src
    if variant.hot:
        assert "d_ocp_qp_ipm_arg_set_warm_start(&hot, &W->arg)" in out
        assert "(double)(iter + extra_iter)" in out
    if variant.arg_lines:
        assert variant.arg_lines + bv.ARG_ANCHOR in out
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler")
    f = tmp_path / "v.c"
    f.write_text(_filled(out))
    r = subprocess.run([cc, "-fsyntax-only", "-Wall", "-Werror", f"-I{hpipm_ocp.casadi_dir() / 'include'}",
                        str(f)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]


def test_a_template_without_the_anchor_is_refused():
    src = hpipm_ocp.TEMPLATE.read_text().replace(bv.ARG_ANCHOR, "")
    with pytest.raises(RuntimeError, match="template changed"):
        bv.patched_template(src, bv.BY_NAME["split-step-1"], SHIFT)
    src = hpipm_ocp.TEMPLATE.read_text().replace("#if CONDENSE\n    d_part_cond_qp_cond(qp", "#if 1\n    (qp")
    with pytest.raises(RuntimeError, match="solve block"):
        bv.patched_template(src, bv.BY_NAME["hot"], SHIFT)


@pytest.mark.parametrize("argv, flag", [(["--variants", "base,nope"], "--variants"),
                                        (["--duration", "0"], "--duration")])
def test_a_bad_flag_exits_2_naming_it(argv, flag, capsys):
    with pytest.raises(SystemExit) as e:
        bv.main(argv)
    assert e.value.code == 2
    assert flag in capsys.readouterr().err
