"""``swarm paper`` regenerates every table of docs/results.md (slow tier).

It runs the real command once (all runs behind docs/results.md, about 50 in-process
simulations) and compares every table marked ``<!-- paper:ID -->`` in docs/results.md with
the regenerated one, so the docs cannot drift from the code. Every row is compared cell for
cell (the figures as printed, so to their rounding), except the rows of :data:`LAST_BITS`:
runs that pass near balanced stops, whose outcome moves with the last bits of numpy's SIMD
loops (another CPU, another order of a sum). Those are held to a stated tolerance.
"""

import re
import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image

from world_sim.paper import FIGURES, TABLES, parse_markdown_tables

pytestmark = pytest.mark.slow

SWARM = str(Path(sys.executable).with_name("swarm"))
DOCS = Path(__file__).resolve().parents[1] / "docs" / "results.md"

# (table, first cells of the row): runs whose figures moved with the last bits (docs/results.md,
# "Table 1, reproduced", the S1 variants): at 71fa997 numpy gave 851.8 mm / 12 robots,
# 6.8 mm and 7272.7 mm where numba (and numpy on 04c8ce5) gave 810.3 / 10, 6.7 and 7237.6.
LAST_BITS = {
    ("s1-variants", ("paper's controller (no escape, no barrier, TS gains alone)",)),
    ("s1-variants", ("+ escape + barrier + gain bound",)),
    ("ablation-composition", ("S3", "soft")),
}
REL = 0.10      # of each figure of a LAST_BITS row
COUNT_ABS = 3   # a count (an integer cell) may move by this much however small it is,
ULP_ABS = 5     # and a decimal figure by five units of its last printed digit

_NUMBER = re.compile(r"-?\d+(?:\.(\d+))?")


def _last_bits(tid: str, row: list[str]) -> bool:
    return any(t == tid and tuple(row[:len(key)]) == key for t, key in LAST_BITS)


def _close(docs: str, fresh: str) -> bool:
    """The two cells say the same up to the tolerance: same words, each number within it."""
    if _NUMBER.sub("#", docs) != _NUMBER.sub("#", fresh):
        return False
    for a, b in zip(_NUMBER.finditer(docs), _NUMBER.finditer(fresh), strict=True):
        places = max(len(a.group(1) or ""), len(b.group(1) or ""))
        floor = ULP_ABS * 10.0 ** -places if places else COUNT_ABS
        x, y = float(a.group(0)), float(b.group(0))
        if abs(x - y) > max(REL * abs(x), floor):
            return False
    return True


def test_the_tolerance_can_fail():
    for docs, fresh in [("810.3", "851.8"), ("10", "12"), ("6.7", "6.8"), ("11.2", "11.5"),
                        ("4760", "4762"), ("-490 .. 499", "-490 .. 499")]:
        assert _close(docs, fresh), (docs, fresh)
    for docs, fresh in [("810.3", "1705.4"), ("0", "4"), ("6.7", "7.5"), ("0.520", "0.407"),
                        ("0.520", "0.580"), ("100 %", "0 %"), ("a", "b"), ("-490 .. 499", "-490")]:
        assert not _close(docs, fresh), (docs, fresh)
    assert _last_bits("ablation-composition", ["S3", "soft", "100 %"])
    assert not _last_bits("ablation-composition", ["S3", "paper", "0 %"])


@pytest.fixture(scope="module")
def paper_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    done = subprocess.run([SWARM, "paper", "--out", str(out), "--jobs", "2", "--quiet"],
                          capture_output=True, text=True, timeout=4 * 3600, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    return out


def test_every_paper_figure_is_drawn(paper_dir):
    for name, _, _ in FIGURES:
        with Image.open(paper_dir / "figures" / name) as im:
            assert im.format == "PNG"
            assert min(im.size) > 100


@pytest.mark.parametrize("tid", TABLES)
def test_docs_table_equals_the_regenerated_one(paper_dir, tid):
    docs = parse_markdown_tables(DOCS.read_text())[tid]
    fresh = parse_markdown_tables((paper_dir / "tables.md").read_text())[tid]
    assert docs[0] == fresh[0], f"{tid}: headings differ"
    for i, (a, b) in enumerate(zip(docs[1], fresh[1], strict=False)):
        if _last_bits(tid, a):
            assert len(a) == len(b), f"{tid} row {i}: docs {a} != regenerated {b}"
            assert all(_close(x, y) for x, y in zip(a, b, strict=True)), \
                f"{tid} row {i} (a last-bits row, within {REL:.0%}): docs {a} != regenerated {b}"
        else:
            assert a == b, f"{tid} row {i}: docs {a} != regenerated {b}"
    assert len(docs[1]) == len(fresh[1]), f"{tid}: {len(docs[1])} rows in docs, {len(fresh[1])} fresh"
