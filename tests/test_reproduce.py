import json
import math

from occplan_cli.reproduce import main


def test_whole_chain_on_a_tiny_configuration(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = ["--preset", "quick", "--synth-frames", "40", "--azimuth-res-deg", "1.0", "--size-px", "128",
            "--m-per-px", "0.8", "--epochs", "1", "--device", "cpu", "--workers", "1", "--fps-runs", "3"]  # fmt: skip
    main(args)
    res = tmp_path / "results"
    t1 = json.loads((res / "table1.json").read_text())["rows"]
    assert list(t1) == ["OL", "DeepFillv2", "Pix2Pix", "Pix2PixHD", "Ours", "GT"]
    for name, row in t1.items():
        for key in ("frechet_px", "aad_deg", "length_pct", "failure_pct"):
            v = row[key]
            assert v is None or (math.isfinite(v) and v >= 0), (name, key, v)
        assert row["aad_deg"] is None or row["aad_deg"] <= 180
        assert 0 <= row["failure_pct"] <= 100
        assert (row["fps"] is None) == (name in ("OL", "GT"))
    t2 = (res / "table2.md").read_text()
    assert "(hard / easy)" in t2 and t2.count("\n|") >= 7
    for name in ("figure1.png", "figure3.png", "table1.tex", "table1.csv", "score.h5"):
        assert (res / name).stat().st_size > 100
    readme = (res / "README.md").read_text()
    assert "machine:" in readme and "commit:" in readme and "Time per stage" in readme
    # A second run finds every artifact up to date and only scores again.
    before = (tmp_path / "models" / "ours.h5").stat().st_mtime_ns
    main(args)
    assert (tmp_path / "models" / "ours.h5").stat().st_mtime_ns == before
