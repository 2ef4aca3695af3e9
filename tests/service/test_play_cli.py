"""`twister play --url` plays through a running service and prints the in-process lines."""
from __future__ import annotations

import re

from server.cli import main
from server.process import LiveServer


def test_play_with_url_prints_a_line_per_turn_and_a_summary(tmp_path, capsys):
    with LiveServer(tmp_path / "cli.sqlite") as srv:
        assert main(["play", "--url", srv.url, "--turns", "1", "--seed", "3"]) == 0
        out, err = capsys.readouterr()
    lines = out.strip().splitlines()
    assert re.match(r"turn +0 +player 0 talos ", lines[0]), lines
    assert re.search(r"\d+ turns, \d+ moves", lines[-1]), lines
    assert f"{srv.url}/games/" in err


def test_play_with_an_unreachable_url_fails_cleanly(capsys):
    assert main(["play", "--url", "http://127.0.0.1:9", "--turns", "1"]) == 1
    assert "unreachable" in capsys.readouterr().err
