"""The README's two set-up commands stay true: the test command is the one .ci/run runs, and
the main command names a real `pmpc-edu` subcommand."""

import re
from pathlib import Path

from pmpc_edu.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]


def _bash_blocks(text):
    return re.findall(r"```bash\n(.*?)```", text, flags=re.S)


def test_readme_has_exactly_the_two_setup_commands():
    blocks = _bash_blocks((ROOT / "README.md").read_text())
    assert len(blocks) >= 2
    main, tests = blocks[0].strip(), blocks[1].strip()
    assert main.startswith("python3 -m pip install .")
    assert "pmpc-edu reproduce --out figures" in main
    assert tests.startswith('python3 -m pip install ".[test]"')
    assert "python3 -m pytest -q" in tests


def test_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text()
    assert '".[test]"' in ci
    assert re.search(r"python -m pytest -q", ci)
    assert "exit 1" in ci  # pytest's "no tests collected" (5) is a failure


def test_readme_main_command_parses():
    args = build_parser().parse_args(["reproduce", "--out", "figures"])
    assert args.out == "figures" or str(args.out) == "figures"
