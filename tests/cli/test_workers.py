"""``--workers``, ``--scheduler`` and ``--connect-timeout`` are the same options with the same
checks for ``clmpc sweep`` and ``clmpc tune`` (:mod:`clmpc_app.cli.workers`): each bad value
is one ``error:`` line and exit status 2, before any folder is made."""

from __future__ import annotations

import pytest

from clmpc_app.cli.command import main

BAD = [
    (["--workers", "0"], "--workers 0: allowed 1 … 1024"),
    (["--workers", "1025"], "--workers 1025: allowed 1 … 1024"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "exclude each other"),
    (["--connect-timeout", "0"], "--connect-timeout 0: allowed more than 0 … 3600 s"),
    (["--connect-timeout", "nan"], "--connect-timeout nan: allowed"),
    (["--connect-timeout", "3601"], "--connect-timeout 3601: allowed"),
    (["--scheduler", "http://127.0.0.1:1"], "unknown scheme 'http'"),
    (["--scheduler", "127.0.0.1:8786"], "--scheduler"),
]


@pytest.mark.parametrize("command", [["sweep", "eps_tol_gamma"], ["tune", "quick"]])
@pytest.mark.parametrize(("options", "message"), BAD)
def test_both_commands_refuse_the_same_bad_worker_options(command, options, message, tmp_path,
                                                           capsys):
    out = tmp_path / "out"
    assert main([*command, "--out", str(out), *options]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0], err
    assert not out.exists()


def test_the_options_read_the_same_in_both_helps(capsys):
    helps = []
    for command in ("sweep", "tune"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        text = " ".join(capsys.readouterr().out.split())
        helps.append(text[text.index("--scheduler ADDRESS run"):text.index("(default 10)")])
    assert helps[0] == helps[1]
