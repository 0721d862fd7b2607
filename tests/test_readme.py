"""The README shows what the code has: the FMU interface table is the one `flexarm interface` prints."""

from pathlib import Path

from flexarm_fmu.interface import markdown_table

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_interface_table_is_the_interface_table():
    text = README.read_text()
    start = text.index("<!-- interface table: flexarm interface --links 3 -->\n") + len(
        "<!-- interface table: flexarm interface --links 3 -->\n")
    end = text.index("\n<!-- end interface table -->")
    assert text[start:end] == markdown_table(3)


RESULTS = Path(__file__).resolve().parent / "data" / "results.json"


def test_readme_results_sections_are_generated_from_the_committed_results():
    """Every results table of the README is render() of tests/data/results.json (the file flexarm demo writes,
    copied on purpose by flexarm readme --results): same numbers at the rounding shown, no stale table."""
    import json

    from harness.results import SECTIONS, readme_sections, render

    found = readme_sections(README.read_text())
    assert set(found) == set(SECTIONS)
    rendered = render(json.loads(RESULTS.read_text()))
    for name in SECTIONS:
        assert found[name] == rendered[name], f"README section {name!r} is stale: run flexarm readme"


def test_committed_results_have_every_variant_at_both_payloads():
    import json

    from flexarm.simulate import VARIANTS

    from harness.demo import PAPER_ROWS

    rows = json.loads(RESULTS.read_text())["stage2"]
    in_process = {(r["variant"], r["payload_kg"]) for r in rows if not r.get("fmu")}
    assert in_process == {(v, p) for v in (*VARIANTS, *PAPER_ROWS) for p in (0.0, 5.0)}
    assert {r["payload_kg"] for r in rows if r.get("fmu")} == {0.0, 5.0}
