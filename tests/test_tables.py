"""The one table writer and number formatter, the preset resolver and ``--publish``."""

from __future__ import annotations

import doctest
from pathlib import Path

import pytest

import placecell.config.loader
import placecell.config.presets
import placecell.tables
from placecell.config import home, load_config, resolve_config
from placecell.errors import ConfigError, DataError
from placecell.studies.publish import nest_headings, publish
from placecell.tables import duration, fmt, markdown_table, millions


@pytest.mark.parametrize(
    "module", [placecell.tables, placecell.config.loader, placecell.config.presets]
)
def test_docstring_examples_hold(module) -> None:
    failures, tried = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert tried > 0 and failures == 0


def test_cells_are_formatted_and_pipes_escaped() -> None:
    lines = markdown_table(["a", "b"], [["x|y", None], [1234, 0.12345]], align="lr")
    assert lines == ["| a | b |", "|---|---:|", "| x\\|y | – |", "| 1,234 | 0.123 |"]
    assert markdown_table(["a"], [["x|y"]], cell=str, escape=False)[-1] == "| x|y |"
    assert fmt(None, missing="") == "" and fmt(1234, thousands=False) == "1234"
    assert fmt(float("inf")) == "–" and fmt(True) == "1"  # a bool prints as the int it is
    with pytest.raises(ValueError, match="2 codes for 1 columns"):
        markdown_table(["a"], [], align="lr")


def test_durations_and_parameter_counts_read_as_papers_print_them() -> None:
    assert [duration(s) for s in (None, 45, 750, 22000)] == [None, "45 s", "12.5 min", "6.1 h"]
    assert [millions(n) for n in (10_349_285, 360_000, 52_100, 12)] == [
        "10.3M",
        "0.36M",
        "52.1k",
        "12",
    ]


def test_presets_resolve_by_name_and_paths_go_under_placecell_home(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert resolve_config("lite").name == "lite.yaml" and resolve_config("lite.yaml").is_file()
    with pytest.raises(ConfigError, match="no preset has that name.*lite"):
        resolve_config(tmp_path / "missing.yaml")
    monkeypatch.delenv("PLACECELL_HOME", raising=False)
    assert home() == Path(".") and load_config("lite").run.runs_dir == Path("runs")
    monkeypatch.setenv("PLACECELL_HOME", str(tmp_path))
    cfg = load_config("demo", ["data.dataroot=/abs/world"])
    assert cfg.run.runs_dir == tmp_path / "runs" and cfg.data.dataroot == Path("/abs/world")
    assert load_config("demo").data.dataroot == tmp_path / "worlds" / "small"


def test_publish_copies_the_table_with_nested_headings_and_the_plots(tmp_path: Path) -> None:
    out, docs = tmp_path / "study", tmp_path / "docs" / "results" / "x"
    out.mkdir()
    (out / "x.md").write_text(
        "# Title\n\n## Part\n\n| a |\n|---|\n| 1 |\n\n![plot](x.png)\n\nafter\n"
        "![far](https://example.org/p.png)\n"
    )
    (out / "x.png").write_bytes(b"\x89PNG...")
    written = publish(out, ["x.md", "x.png"], docs)
    assert [p.name for p in written] == ["x.md", "x.png"]
    text = (docs / "x.md").read_text()
    assert text.startswith("### Title\n\n#### Part\n")
    # the page places the study's own plots; a picture from elsewhere stays
    assert "(x.png)" not in text and "| 1 |\n\nafter\n![far](https://example.org/p.png)" in text
    assert (docs / "x.png").read_bytes() == b"\x89PNG..."
    assert nest_headings("#hashtag, not a heading") == "#hashtag, not a heading"
    with pytest.raises(DataError, match="did not write"):
        publish(out, ["missing.png"], docs)
