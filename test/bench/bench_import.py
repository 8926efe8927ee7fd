"""Import benchmark: the shared NRW tile tiled 50×/150×/300× (ids and coordinates offset).

For each size, in fresh subprocesses, ``BENCH_ROUNDS`` (default 3) rounds of a bare lxml iterparse
pass over the file (every element's end event, cleared) followed by the full ``cityar`` import;
prints MB/s, objects/s, peak RSS of the importer and of its worker process (which reads the file),
their peak PSS together (the memory they use, sampled in one more, untimed import: reading
/proc/PID/smaps_rollup of both every 20 ms took ~6 ms a time, a sixth of a core, which the timed
rounds would lose to it, ×150 ratio ~0.3 higher) and the time ratio import / bare pass, of
the best round of each, of their medians and of each round (its two runs back to back). This
machine is a guest whose hypervisor at times gives its CPU time to others ("steal", /proc/stat;
printed): the import, on both cores, loses up to 1.6× then, the bare pass, on one, less, so one
pair of runs says little: the best of each is the figure least disturbed, the medians show the
spread. CPU seconds include the worker's. Targets (issue 3): peak memory ≤ 150 MB at every size,
ratio ≤ 3.
Run: ``.venv/bin/pytest test/bench/bench_import.py -s -o addopts=""`` (sizes via BENCH_TILES,
e.g. ``BENCH_TILES=5,20``; rounds via BENCH_ROUNDS).
"""

from __future__ import annotations

import json
import math
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest

TILE = "LoD2_32_280_5657_1_NW.gml"
SIZES = [int(n) for n in os.environ.get("BENCH_TILES", "50,150,300").split(",")]
ROUNDS = int(os.environ.get("BENCH_ROUNDS", "3"))

_BARE = """
import json, resource, sys, time
from lxml import etree
t = time.perf_counter()
n = 0
for _, el in etree.iterparse(sys.argv[1], events=("end",)):
    el.clear()
    n += 1
u = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({"s": time.perf_counter() - t, "elements": n, "cpu_s": u.ru_utime + u.ru_stime,
                  "rss_mb": u.ru_maxrss / 1024}))
"""
_IMPORT = """
import json, resource, sys, time
from pathlib import Path
from cityar_import.importer import import_files
t = time.perf_counter()
s = import_files([Path(sys.argv[1])], Path(sys.argv[2]), replace=True, progress=False)
f = s.files[0]
u = resource.getrusage(resource.RUSAGE_SELF)
w = resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({"s": time.perf_counter() - t, "objects": sum(f.classes.values()),
                  "polygons": f.polygons, "triangles": f.triangles,
                  "cpu_s": u.ru_utime + u.ru_stime + w.ru_utime + w.ru_stime,
                  "rss_mb": u.ru_maxrss / 1024, "worker_rss_mb": w.ru_maxrss / 1024}))
"""


def _template(text: str) -> tuple[str, str, str]:
    """Split the tile into header / member body / footer; make the body a str.format template.

    Coordinates are offset by whole kilometres, so only the thousands of each x (279–281 km) and
    y (5656–5658 km) change: they become ``{x279}``… / ``{y5657}``… fields; gml:ids and
    xlink:hrefs get a ``{s}`` suffix field.
    """
    first = text.index("<core:cityObjectMember>")
    last = text.rindex("</core:cityObjectMember>") + len("</core:cityObjectMember>")
    header, body, footer = text[:first], text[first:last], text[last:]
    body = body.replace("{", "{{").replace("}", "}}")
    body = re.sub(r'gml:id="([^"]+)"', r'gml:id="\1{s}"', body)
    body = re.sub(r'xlink:href="#([^"]+)"', r'xlink:href="#\1{s}"', body)

    def coords(m: re.Match[str]) -> str:
        values = m.group(2).split()
        out = []
        for i, v in enumerate(values):
            axis = i % 3
            if axis == 0:
                out.append("{x" + v[:3] + "}" + v[3:])
            elif axis == 1:
                out.append("{y" + v[:4] + "}" + v[4:])
            else:
                out.append(v)
        return m.group(1) + " ".join(out) + m.group(3)

    body = re.sub(r"(<gml:posList[^>]*>)([^<]*)(</gml:posList>)", coords, body)
    return header, body, footer


def make_tiled(src: Path, dst: Path, n: int) -> None:
    """Write ``n`` copies of the tile's buildings in a grid of 1 km cells."""
    header, body, footer = _template(src.read_text(encoding="utf-8"))
    cols = math.ceil(math.sqrt(n))
    rows = math.ceil(n / cols)
    header = re.sub(
        r"<gml:upperCorner([^>]*)>281000\.0 5658000\.0",
        rf"<gml:upperCorner\1>{280000 + cols * 1000}.0 {5657000 + rows * 1000}.0",
        header,
    )
    with dst.open("w", encoding="utf-8") as f:
        f.write(header)
        for k in range(n):
            dx, dy = k % cols, k // cols
            fields = {f"x{x}": str(x + dx) for x in (279, 280, 281)}
            fields.update({f"y{y}": str(y + dy) for y in (5656, 5657, 5658)})
            f.write(body.format(s=f"_{k}", **fields))
        f.write(footer)


def _pss_mb(pid: int) -> float:
    """Proportional set size of ``pid`` and its child processes (MB): pages the worker shares
    with the importer since the fork count half to each, unlike in the RSS of either."""
    total_kb = 0
    pids = [pid]
    try:
        for task in Path(f"/proc/{pid}/task").iterdir():
            pids += [int(c) for c in (task / "children").read_text().split()]
    except OSError:
        pass
    for p in pids:
        try:
            for line in Path(f"/proc/{p}/smaps_rollup").read_text().splitlines():
                if line.startswith("Pss:"):
                    total_kb += int(line.split()[1])
        except OSError:
            continue
    return total_kb / 1024


def _steal_ticks() -> int:
    """CPU time the hypervisor gave to other guests, all CPUs (clock ticks, /proc/stat)."""
    for line in Path("/proc/stat").read_text().splitlines():
        fields = line.split()
        if fields[0] == "cpu":
            return int(fields[8]) if len(fields) > 8 else 0
    return 0


def _run(script: str, *args: str, sample_pss: bool = False) -> dict[str, float]:
    """Run ``script`` in a fresh interpreter; its JSON line plus the share of the machine's CPU
    time stolen by the hypervisor meanwhile (%) and, with ``sample_pss``, the peak PSS sampled
    every 20 ms (else 0: the sampling costs the run CPU time)."""
    steal_before, start = _steal_ticks(), time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-c", script, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    peak_pss = 0.0
    while sample_pss and proc.poll() is None:
        peak_pss = max(peak_pss, _pss_mb(proc.pid))
        time.sleep(0.02)
    out, err = proc.communicate()
    assert proc.returncode == 0, err
    ticks = (time.perf_counter() - start) * os.sysconf("SC_CLK_TCK") * (os.cpu_count() or 1)
    steal_pct = 100 * (_steal_ticks() - steal_before) / ticks
    return {**json.loads(out.strip().splitlines()[-1]), "pss_mb": peak_pss, "steal_pct": steal_pct}


@pytest.mark.timeout(3600)
def test_import_benchmark(sample_citygml: Path, tmp_path: Path) -> None:
    src = sample_citygml / TILE
    rows = []
    for n in SIZES:
        gml = tmp_path / f"tiled_{n}.gml"
        db = tmp_path / f"tiled_{n}.sqlite"
        make_tiled(src, gml, n)
        mb = gml.stat().st_size / 1e6
        bares, fulls = [], []
        for _ in range(ROUNDS):
            bares.append(_run(_BARE, str(gml)))
            fulls.append(_run(_IMPORT, str(gml), str(db)))
        memory = _run(_IMPORT, str(gml), str(db), sample_pss=True)
        rows.append((n, mb, bares, fulls, memory, db.stat().st_size / 1e6))
        gml.unlink()
        db.unlink()
    print()
    print(
        f"{'tiles':>5} {'file MB':>8} {'bare s':>7} {'import s':>8} {'MB/s':>6} {'objects':>8} "
        f"{'obj/s':>7} {'polygons':>8} {'ratio':>6} {'median':>6} {'rounds':>9} {'cpu ratio':>9} "
        f"{'RSS MB':>7} "
        f"{'worker RSS':>10} {'PSS MB':>7} {'bare RSS':>8} {'DB MB':>7} {'steal %':>7}"
    )
    for n, mb, bares, fulls, memory, db_mb in rows:
        bare = min(bares, key=lambda r: r["s"])
        full = min(fulls, key=lambda r: r["s"])
        median = statistics.median(f["s"] for f in fulls) / statistics.median(b["s"] for b in bares)
        in_round = [f["s"] / b["s"] for b, f in zip(bares, fulls, strict=True)]
        print(
            f"{n:>5} {mb:>8.1f} {bare['s']:>7.2f} {full['s']:>8.2f} {mb / full['s']:>6.1f} "
            f"{full['objects']:>8.0f} {full['objects'] / full['s']:>7.0f} "
            f"{full['polygons']:>8.0f} {full['s'] / bare['s']:>6.2f} {median:>6.2f} "
            f"{f'{min(in_round):.2f}-{max(in_round):.2f}':>9} "
            f"{full['cpu_s'] / bare['cpu_s']:>9.2f} "
            f"{max(f['rss_mb'] for f in [*fulls, memory]):>7.1f} "
            f"{max(f['worker_rss_mb'] for f in [*fulls, memory]):>10.1f} "
            f"{memory['pss_mb']:>7.1f} {bare['rss_mb']:>8.1f} {db_mb:>7.1f} "
            f"{max(bare['steal_pct'], full['steal_pct']):>7.1f}"
        )
    print(
        f"(best of {ROUNDS} rounds of each; 'median': the ratio of the medians; 'rounds': each "
        "round's import over its own bare pass, run just before it (lowest-highest); memory: the "
        "peak over the rounds and one more import, the only one whose PSS is sampled; steal: CPU "
        "time the hypervisor gave other guests during the best rounds, share of this machine's)"
    )
    per_tile = {(f["objects"] - 1) / n for n, _, _, fulls, _, _ in rows for f in fulls}
    assert len(per_tile) == 1, f"object counts not proportional to the tiles: {per_tile}"
