"""``python -m bench.robustness --only ambient``: the altitude and weather section replaced in
the report file, everything before it kept; ``--only sea-level``: the other way round; a file
without the section refused, naming the file."""

from __future__ import annotations

import pytest

from bench import ambient_cells, robustness


def test_replace_section_keeps_the_sea_level_report_and_replaces_the_ambient_one(tmp_path):
    path = tmp_path / "robustness.md"
    before = "# Robustness\n\n## Against the targets\n\n| a | b |\n"
    text = before + "\n" + ambient_cells.SECTION + "\n\nold figures\n\n### Fault-free drives\n"
    new = [ambient_cells.SECTION, "", "new figures"]
    out = ambient_cells.replace_section(text, new, path)
    assert out == before + "\n" + "\n".join(new) + "\n"
    assert "old figures" not in out
    with pytest.raises(ValueError, match=r"robustness\.md: no '## Altitude and weather"):
        ambient_cells.replace_section(before, new, path)


def test_replace_section_keeps_the_sections_after_it(tmp_path):
    after = "## Two faults at once (issue 21)\n\npair figures\n"
    text = "# R\n\n" + ambient_cells.SECTION + "\n\nold figures\n\n### Drives\n\n" + after
    out = ambient_cells.replace_section(text, [ambient_cells.SECTION, "", "new"], tmp_path / "r.md")
    assert out == "# R\n\n" + ambient_cells.SECTION + "\n\nnew\n\n" + after


def test_only_ambient_refuses_a_report_file_without_the_section(tmp_path, capsys):
    path = tmp_path / "report.md"
    path.write_text("# Robustness\n\nno ambient section here\n")
    with pytest.raises(SystemExit):
        robustness.main(["--only", "ambient", "--out", str(path), "--workers", "1"])
    assert "report.md: no '## Altitude and weather (issue 19)' section" in capsys.readouterr().err
    assert path.read_text() == "# Robustness\n\nno ambient section here\n"


def test_the_drive_plan_counts_at_least_ten_hours_after_the_learning_phase():
    count, drive_s = ambient_cells.drive_plan(quick=False)
    assert count * (drive_s - robustness.ONSET_S) / 3600.0 >= 10.0
    assert ambient_cells.drive_plan(quick=True) == (2, 180.0)


def test_only_sea_level_refuses_a_report_file_without_the_sections_it_keeps(tmp_path, capsys):
    path = tmp_path / "report.md"
    path.write_text("# Robustness\n\nno ambient section here\n")
    with pytest.raises(SystemExit):
        robustness.main(["--only", "sea-level", "--out", str(path), "--workers", "1"])
    assert "report.md: no '## Altitude and weather (issue 19)' section" in capsys.readouterr().err
    assert path.read_text() == "# Robustness\n\nno ambient section here\n"


def test_only_sea_level_keeps_the_later_sections_as_they_are(tmp_path):
    kept = ambient_cells.SECTION + "\n\nambient figures\n\n## Two faults (issue 21)\n\npairs\n"
    path = tmp_path / "report.md"
    path.write_text("# Robustness\n\nold sea-level figures\n\n" + kept)
    parser = robustness.argparse.ArgumentParser()
    assert robustness._kept_sections(path, parser) == kept.rstrip("\n").split("\n")
