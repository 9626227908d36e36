"""``python -m benchmarks.stream`` runs the stream command as a user does, beside the
handcrafted-only pipeline, on a small grid, and writes the docs' table."""

import numpy as np
import pytest

from benchmarks import stream as bench_stream


def test_bench_stream_prints_rates_and_stages(capsys, tmp_path):
    out = tmp_path / "bench"
    assert bench_stream.main(["--n", "5", "--grid-size", "64", "--resolution", "0.25",
                              "--ros-out", "--out", str(out)]) == 0  # fmt: skip
    text = capsys.readouterr().out
    for row in ("rate (Hz, steady state, wall)", "CPU time per cloud", "segmentation (ms)",
                "network (ms)", "handcrafted (ms)", "write (ms)", "riskcvar-stream (default)",
                "--workers 1 --compress", "handcrafted only, in turn", "64 x 64 cells of 0.25 m",
                "target >= 20 Hz"):  # fmt: skip
        assert row in text, row
    rate_row = next(line for line in text.splitlines() if line.startswith("| rate"))
    assert all(float(v) > 0 for v in rate_row.split("|")[2:6])
    assert "riskcvar-stream (default)" in (out / "tables" / "stream-rates.md").read_text()


def test_soak_records_memory_and_rate(capsys, tmp_path):
    """A short soak: the table has a row per block and the verdict lines; memory is finite;
    ``--rejudge`` writes the same table again from its csv."""
    import pandas as pd

    from benchmarks import soak

    soak.main(["--clouds", "24", "--block", "8", "--workers", "1", "--rounds", "1",
               "--compare", "4", "--out", str(tmp_path)])  # fmt: skip
    text = capsys.readouterr().out
    assert "RSS growth after the warm-up block" in text and "rate drift" in text
    assert "fresh processes, after the soak over before it (1 rounds of 4 clouds" in text
    race = pd.read_csv(tmp_path / "soak_race.csv")
    assert sorted(zip(race["phase"], race["side"], strict=True)) == [
        ("end", "fresh"),
        ("end", "soak"),
        ("start", "fresh"),
        ("start", "soak"),
    ]
    assert race["rate_hz"].gt(0).all()
    assert race["cpu_ms"].gt(0).all() and race["rss_mb"].gt(0).all()
    assert "CPU time per cloud, the same two blocks" in text and "least-squares trend" in text
    rows = pd.read_csv(tmp_path / "soak.csv")
    assert list(rows["clouds"]) == [0, 8, 16, 24]
    assert rows["rss_mb"].gt(0).all() and rows["rate_hz"].iloc[1:].gt(0).all()
    assert rows["cpu_ms"].iloc[1:].gt(0).all()
    assert np.isnan(rows["probe_ms"].iloc[0]) and rows["probe_ms"].iloc[1:].gt(0).all()
    assert "rate x probe time" in text
    assert (tmp_path / "soak.png").stat().st_size > 0
    table = (tmp_path / "tables" / "soak.md").read_text()
    assert "soak" in table
    (tmp_path / "tables" / "soak.md").unlink()
    soak.main(["--rejudge", "--out", str(tmp_path)])  # the same table from soak.csv, no run
    assert (tmp_path / "tables" / "soak.md").read_text() == table


def test_the_host_probe_cancels_a_slower_host():
    """A host twice as slow halves the rate and doubles the probe's time: rate x probe time
    stays, and the normalised line says 0 % where the raw drift says -50 %."""
    import pandas as pd

    from benchmarks.soak import verdict

    rows = pd.DataFrame({"seconds": [0.0, 10, 20, 30, 40], "rss_mb": 100.0,
                         "rate_hz": [np.nan, 10, 10, 7.5, 5], "cpu_ms": 100.0,
                         "probe_ms": [np.nan, 10, 10, 13.333333, 20]})  # fmt: skip
    _, drift, lines = verdict(rows)
    assert drift == pytest.approx(0.5)
    assert "+0.0% the two blocks" in lines[-1] and "+0.0% the trend" in lines[-1]
    assert not any("probe" in ln for ln in verdict(rows.drop(columns="probe_ms"))[2])


def test_the_race_against_fresh_processes_is_the_verdict():
    """With races, the drift is the soak's median rate ratio to fresh processes after the
    soak over the same before it, not the two blocks twenty minutes apart: a host that slowed
    by half fails the raw figure, while a soak stream that keeps its ratio to a fresh one
    passes, even where it was slower than a fresh one from the start; one whose ratio falls
    by a fifth fails."""
    import pandas as pd

    from benchmarks.soak import verdict

    rows = pd.DataFrame({"seconds": [0.0, 10, 20, 30, 40], "rss_mb": 100.0,
                         "rate_hz": [np.nan, 10, 10, 7.5, 5], "cpu_ms": 100.0})  # fmt: skip
    side = ["soak", "fresh", "fresh", "soak", "soak", "fresh"]
    start = pd.DataFrame({"phase": "start", "round": [0, 0, 1, 1, 2, 2], "side": side,
                          "clouds": 300, "rate_hz": [9.0, 10, 10, 9, 9, 10],
                          "cpu_ms": 100.0})  # fmt: skip
    end = start.assign(phase="end", rate_hz=[4.5, 5.0, 6.0, 5.4, 4.0, 4.0])
    _, drift, lines = verdict(rows, pd.concat([start, end]))
    assert drift == pytest.approx(0.0)  # -10 % before and after (the median of -10, -10, 0)
    assert "3 rounds of 300 clouds a side each time): +0.0% (limit 10%): within" in lines[1]
    assert lines[2].startswith("before the soak, soak / fresh: rate -10.0% (-10.0% to -10.0%)")
    assert "4.50 / 5.00 Hz, 5.40 / 6.00 Hz, 4.00 / 4.00 Hz" in lines[3]
    assert lines[4] == "rate drift, last block against the first steady one: -50.0%"
    assert verdict(rows)[1] == pytest.approx(0.5)  # no races: the two blocks judge
    slower = end.assign(rate_hz=np.where(end["side"] == "soak", 3.6, 5.0))
    _, drift, lines = verdict(rows, pd.concat([start, slower]))
    assert drift == pytest.approx(0.2) and "NOT within" in lines[1]  # 0.72 / 0.9


def test_soak_trend_and_drift():
    """The trend is the fitted line's change over the run, as a fraction of the mean; the
    two-block drift sees only the ends."""
    import pandas as pd

    from benchmarks.soak import _drift, _trend

    t = pd.DataFrame({"seconds": [0.0, 10, 20, 30], "rate_hz": [10.0, 11, 12, 13]})
    assert _trend(t, "rate_hz") == pytest.approx(3 / 11.5)
    assert _drift(t["rate_hz"]) == pytest.approx(0.3)
    flat = t.assign(rate_hz=[10.0, 12, 8, 10])
    assert _trend(flat, "rate_hz") == pytest.approx(-0.12)


def test_bench_stream_grids_table(capsys, tmp_path):
    """--grids times the default stream per model and grid and names its table by --label."""
    out = tmp_path / "bench"
    assert bench_stream.main(["--n", "5", "--grids", "32:0.25", "48:0.25", "--out", str(out),
                              "--label", "quiet"]) == 0  # fmt: skip
    text = (out / "tables" / "stream-grids-quiet.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| shipped")]
    assert len(rows) == 2 and "32 x 32 at 0.25 m" in rows[0] and "48 x 48" in rows[1]
    assert all(float(row.split("|")[3]) > 0 for row in rows)  # the rate
    with pytest.raises(SystemExit):
        bench_stream.main(["--grids", "400"])
