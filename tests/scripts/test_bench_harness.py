"""The benchmarks' harness: one markdown table, the BENCHMARKS.md section writer; and the
plots' data apart from the drawing (a decision tree's layout)."""

from __future__ import annotations

from fractions import Fraction

import pytest

from scripts.bench.harness import table, write_section


def test_table_is_the_markdown_written_by_hand():
    got = table(("H", "method", "median"), [[5, "eps-cegis", "12 ms"], [10, "z3", "-"]], "rlr")
    assert got == ("| H | method | median |\n"
                   "|---:|---|---:|\n"
                   "| 5 | eps-cegis | 12 ms |\n"
                   "| 10 | z3 | - |")
    assert table(("a",), []) == "| a |\n|---|"
    with pytest.raises(ValueError, match="2 letters for 3 columns"):
        table(("a", "b", "c"), [], "rl")


def test_write_section_replaces_only_its_own_section(tmp_path):
    md = tmp_path / "BENCHMARKS.md"
    md.write_text("# Benchmarks\n\nintro\n\n## A\n\nold a\n\n## B\n\nold b\n")
    write_section("## A", "## A\n\nnew a\n", md)
    assert md.read_text() == "# Benchmarks\n\nintro\n\n## A\n\nnew a\n\n## B\n\nold b\n"
    write_section("## C", "## C\n\nc\n", md)  # a new section is appended
    assert md.read_text().endswith("## B\n\nold b\n\n## C\n\nc\n")
    write_section("## B", "## B\n\nnew b", md)  # the last section, without a newline
    assert md.read_text().count("## ") == 3 and "new b\n\n## C" in md.read_text()


def test_tree_layout_centres_parents_on_their_children():
    """Against a tree built by hand: leaves at y = 0, 1, 2 in order, each parent at the
    mean of its children's y, x = the depth, one edge per branch with its w cell."""
    from scripts.plots.tree import tree_layout
    from synth.trees import Branch, DecisionTree

    def leaf(u):
        return DecisionTree((Fraction(u),), ())

    mid = DecisionTree((Fraction(1),), (Branch((Fraction(0),), (Fraction(1),), leaf(2)),
                                        Branch((Fraction(1),), (Fraction(2),), leaf(3))))
    root = DecisionTree((Fraction(0),), (Branch((Fraction(-1),), (Fraction(0),), mid),
                                         Branch((Fraction(0),), (Fraction(1),), leaf(4))))
    lay = tree_layout(root)
    assert lay.leaves == 3
    by_u = {node.u[0]: lay.pos[i] for i, node, _d in lay.nodes}
    assert by_u[2] == (2.0, 0.0) and by_u[3] == (2.0, 1.0) and by_u[4] == (1.0, 2.0)
    assert by_u[1] == (1.0, 0.5) and by_u[0] == (0.0, 1.25)
    assert [c for _a, _b, c in lay.edges] == ["w1 in [0, 1]", "w1 in [1, 2]", "w0 in [-1, 0]",
                                              "w0 in [0, 1]"]
