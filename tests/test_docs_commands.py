"""The docs' quick commands run, from any folder, and give the numbers the docs print (issue 21).

Every ``sh`` block right after an ``<!-- agv:doc-test -->`` marker in README.md or docs/*.md
takes under a minute; each runs here with bash in an empty temporary folder (so a path that
exists only beside the checkout fails), with ``SHARED`` set to the shared data folder and
``IMG`` to a temporary folder. Fault guarded against: docs whose commands no longer run, or
whose tables no longer match what the commands print.
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
MARK = "<!-- agv:doc-test -->"
BLOCK = re.compile(r"<!-- agv:doc-test -->\n```sh\n(.*?)```", re.S)


def tagged_blocks() -> list[tuple[str, int, str]]:
    out = []
    for doc in [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]:
        text = doc.read_text()
        assert text.count(MARK) == len(BLOCK.findall(text)), f"{doc.name}: a marker without a sh block"
        for k, m in enumerate(BLOCK.finditer(text)):
            out.append((doc.name, k, m.group(1)))
    return out


BLOCKS = tagged_blocks()


def run_block(code: str, cwd: Path, shared: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, SHARED=str(shared), IMG=str(cwd / "img"), MPLBACKEND="Agg",
               PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    return subprocess.run(["bash", "-euo", "pipefail", "-c", code], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


def test_the_docs_have_tagged_commands():
    names = {doc for doc, _, _ in BLOCKS}
    assert {"simulator.md", "courses.md", "deploy.md"} <= names


@pytest.mark.parametrize("doc,k,code", BLOCKS, ids=[f"{d}#{k}" for d, k, _ in BLOCKS])
def test_a_tagged_block_runs_from_an_empty_folder(doc, k, code, tmp_path, shared_dir):
    assert "../shared" not in code and "/work/" not in code
    proc = run_block(code, tmp_path, shared_dir)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    if doc == "simulator.md":
        check_simulator_table(tmp_path)
    if doc == "deploy.md":
        check_deploy_hil_figures(tmp_path)
    if doc == "courses.md":
        report = json.loads((tmp_path / "square-spiral-check.json").read_text())
        assert report["ok"] is True


def _table_rows(doc: str, header_start: str) -> dict[str, list[str]]:
    text = (REPO / "docs" / doc).read_text()
    i = text.index(header_start)
    rows = {}
    for line in text[i:].splitlines()[2:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0]] = cells
    return rows


def check_simulator_table(tmp: Path) -> None:
    """docs/simulator.md's Riverside / square-spiral table = the summaries just produced."""
    rows = _table_rows("simulator.md", "| course | completed | time |")
    assert set(rows) == {"riverside", "square-spiral"}
    for course, cells in rows.items():
        s = json.loads((tmp / f"out/sim-{course}.json").read_text())
        assert cells[1] == ("yes" if s["completed"] else "no")
        assert cells[2] == f"{s['time_s']:.1f} s"
        assert cells[3] == f"{s['waypoints_reached']}/{s['waypoints_total']} / {s['waypoints_hit_3m']}"
        assert cells[4] == f"{s['cross_track_rms_m']:.2f} / {s['cross_track_max_m']:.2f} m"
        body = s["corridor_violation_body_s"]   # the footprint's time out, noted when not 0
        assert cells[5] == f"{s['corridor_violation_s']:.2f} s" + (
            f" (body: {body:.1f} s)" if body > 0 else "")
        assert cells[6] == f"{s['lat_accel_max_mps2']:.2f} m/s^2"
        for f in ("path", "speed", "errors", "commands"):
            assert (tmp / "img" / f"sim_{course}_pd_{f}.png").exists()


def check_deploy_hil_figures(tmp: Path) -> None:
    """docs/deploy.md's "HIL ...; sim ..." sentence: the sim figures are the command's own, and
    the HIL figures (a run of over a minute, not repeated here) stay within 10 % of them.
    Fault guarded against: the page's HIL figures left behind by a change of the code (issue 21:
    6.30 m documented against 3.25 m)."""
    text = " ".join((REPO / "docs" / "deploy.md").read_text().split())
    m = re.search(r"HIL ([0-9.]+) s, cross-track rms ([0-9.]+) m, max ([0-9.]+) m; "
                  r"sim ([0-9.]+) s, ([0-9.]+) m, ([0-9.]+) m", text)
    assert m is not None
    hil, doc_sim = [float(x) for x in m.groups()[:3]], m.groups()[3:]
    s = json.loads((tmp / "out/deploy-sim.json").read_text())
    sim = (s["time_s"], s["cross_track_rms_m"], s["cross_track_max_m"])
    assert doc_sim == (f"{sim[0]:.1f}", f"{sim[1]:.2f}", f"{sim[2]:.2f}")
    for h, v in zip(hil, sim):
        assert abs(h - v) <= 0.10 * v, (hil, sim)
