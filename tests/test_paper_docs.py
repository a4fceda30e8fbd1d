"""``swarm paper`` regenerates every table of docs/results.md, cell for cell (slow tier).

It runs the real command once (all runs behind docs/results.md, about 50 in-process
simulations) and compares every table marked ``<!-- paper:ID -->`` in docs/results.md with
the regenerated one, so the docs cannot drift from the code.
"""

import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image

from world_sim.paper import FIGURES, TABLES, parse_markdown_tables

pytestmark = pytest.mark.slow

SWARM = str(Path(sys.executable).with_name("swarm"))
DOCS = Path(__file__).resolve().parents[1] / "docs" / "results.md"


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
        assert a == b, f"{tid} row {i}: docs {a} != regenerated {b}"
    assert len(docs[1]) == len(fresh[1]), f"{tid}: {len(docs[1])} rows in docs, {len(fresh[1])} fresh"
