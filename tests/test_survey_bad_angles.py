"""Stations files with impossible angles or broken data are refused like the CSV reader does:
exit 2, one line naming the file and where (before: WITSML 190° or −36.5° and LAS 190° were
taken; a LAS text cell or an empty ~ASCII section ended in a traceback)."""
from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def formats(tmp_path_factory):
    import subprocess
    import sys

    d = tmp_path_factory.mktemp("fmt")
    (d / "st.csv").write_text("md_m,inc_deg,azi_deg\n0,0,0\n30,2,45\n60,5,50\n90,9,52\n")
    for ext in ("las", "xml"):
        r = subprocess.run([sys.executable, "-m", "nearbit.cli.main", "survey", str(d / "st.csv"), "-o",
                            str(d / f"st.{ext}")], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
    return d


def _las_rows(text):
    head, rows = text.split("~ASCII", 1)
    first, *data = rows.split("\n")
    return head + "~ASCII" + first, [r for r in data if r.strip()]


@pytest.mark.parametrize("edit,needle", [
    ("inc190", "outside 0..180"),
    ("text", "not a number"),
    ("empty", "no data rows"),
])
def test_las_refusals(cli, formats, tmp_path, edit, needle):
    head, rows = _las_rows((formats / "st.las").read_text())
    if edit == "inc190":
        parts = rows[2].split()
        parts[1] = "190.000000"
        rows[2] = "   ".join(parts)
    elif edit == "text":
        parts = rows[2].split()
        parts[1] = "abc"
        rows[2] = "   ".join(parts)
    else:
        rows = []
    path = tmp_path / "bad.las"
    path.write_text(head + "\n" + "\n".join(rows) + "\n")
    p = cli("survey", path, "-o", tmp_path / "o.csv")
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and needle in p.stderr, p.stderr
    assert "bad.las" in p.stderr


@pytest.mark.parametrize("value", ["190", "-36.5"])
def test_witsml_inclination_out_of_range(cli, formats, tmp_path, value):
    text = (formats / "st.xml").read_text().replace('<incl uom="dega">5</incl>', f'<incl uom="dega">{value}</incl>')
    path = tmp_path / "bad.xml"
    path.write_text(text)
    p = cli("survey", path, "-o", tmp_path / "o.csv")
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert "inclination" in p.stderr and "outside 0..180" in p.stderr and "line" in p.stderr
