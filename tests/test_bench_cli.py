"""``fieldplan bench planning --plot-from``: the one benchmark path that runs no solver."""

from __future__ import annotations

from fieldplan.cli import main

HEADER = "case,method,init,M,N,A,repeats,total_s,status\n"


def test_plot_from_earlier_results_draws_one_figure(tmp_path) -> None:
    a = tmp_path / "a.csv"
    b = tmp_path / "b.csv"
    a.write_text(
        HEADER + "single,fast,linear,1,101,64,3,0.3,ok\nm8,fast,linear,8,201,64,3,9.0,ok\n"
    )
    b.write_text(HEADER + "m16,fast,linear,16,401,144,1,88.6,ok\nm32,fast,,,,,0,,timeout\n")
    out = tmp_path / "new" / "dir"
    assert main(["bench", "planning", "--plot-from", str(a), str(b), "--out", str(out)]) == 0
    assert (out / "time.png").stat().st_size > 1000


def test_plot_from_bad_files_is_one_line_and_exit_2(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    for path in (bad, tmp_path / "missing.csv"):
        code = main(["bench", "planning", "--plot-from", str(path), "--out", str(tmp_path)])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and str(path) in err[0]
    assert not (tmp_path / "time.png").exists()
    broken = tmp_path / "broken.csv"
    broken.write_text(HEADER + "m8,fast,linear,eight,201,64,3,9.0,ok\n")
    assert main(["bench", "planning", "--plot-from", str(broken), "--out", str(tmp_path)]) == 2
    assert "M" in capsys.readouterr().err
