"""Tests of pmpc_edu.cli: ``pmpc-edu scenario list|show``."""

from pathlib import Path

import pytest

from pmpc_edu import cli
from pmpc_edu.scenarios import available, load

DATA = Path(__file__).parent / "data" / "scenarios"


def _rows(out: str) -> dict:
    """Table rows keyed by their first column."""
    return {line.split()[0]: line for line in out.splitlines() if line.split()}


def test_show_paper_prints_every_key_with_its_source(capsys):
    pytest.importorskip("pmpc_edu.obstacles")
    assert cli.main(["scenario", "show", "paper"]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    rows = _rows(out)
    sc = load("paper")
    for key, (source, note) in sc.provenance.items():
        assert key in rows, key
        assert f" {source} " in rows[key] and note in rows[key]
    assert sc.sha256[:12] in out


def test_show_user_file(capsys):
    path = DATA / "short_channel.toml"
    assert cli.main(["scenario", "show", str(path)]) == 0
    out = capsys.readouterr().out
    assert "scenario short_channel" in out
    assert "cross_track_starboard" in out and "cross_track_port" in out
    assert set(load(path).provenance) <= set(_rows(out))


def test_list(capsys):
    assert cli.main(["scenario", "list"]) == 0
    assert capsys.readouterr().out.split() == available()


def test_bad_file_returns_2_naming_the_key(tmp_path, capsys):
    text = (DATA / "short_channel.toml").read_text(encoding="utf-8")
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("eps = { value = 0.1,", "eps = { value = 1.5,", 1))
    assert cli.main(["scenario", "show", str(bad)]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.startswith("pmpc-edu: error: mpc.eps:")
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_unknown_name_returns_2(capsys):
    assert cli.main(["scenario", "show", "no_such_scenario"]) == 2
    err = capsys.readouterr().err
    assert "unknown scenario 'no_such_scenario'" in err and "paper" in err


def test_bad_toml_message_is_one_line(tmp_path, capsys):
    bad = tmp_path / "broken.toml"
    bad.write_text("[meta\nname = 1\n")
    assert cli.main(["scenario", "show", str(bad)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "TOML" in err


@pytest.mark.parametrize(
    "argv", [[], ["scenario"], ["scenario", "show"], ["nope"], ["scenario", "drop", "x"]]
)
def test_bad_usage_returns_2(argv, capsys):
    assert cli.main(argv) == 2
    assert "usage" in capsys.readouterr().err


def test_help_returns_0(capsys):
    assert cli.main(["--help"]) == 0
    assert "scenario" in capsys.readouterr().out


def test_parser_has_one_subcommand_per_adder():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert {"scenario", "simulate", "reproduce"} <= set(sub.choices)
    assert len(cli._COMMANDS) == len(sub.choices)
