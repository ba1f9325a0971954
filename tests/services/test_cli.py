"""`wblc-hil --help` names what each subcommand takes: every bench target, the can command."""

from __future__ import annotations

import pytest

from wblc_hil.services.bench import TARGETS
from wblc_hil.services.cli import COMMANDS, main


def test_help_lists_every_bench_target_and_command(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    bench = next(line for line in out.splitlines() if line.strip().startswith("bench"))
    for target in TARGETS:
        assert target in bench, (target, bench)
    for name in COMMANDS:
        assert name in out
    assert "summarise a CAN log" in out
