"""Protocol options on real processes: ``agent --protocol-option`` and ``fleet --scenario``
(in-process, no network, no processes)."""

from __future__ import annotations

from pathlib import Path

import pytest

from encircle.cli import main
from encircle.geo import Reference
from encircle.mission import Mission, save_mission
from encircle.runtime.agent import AgentConfig, core_config_for
from encircle.shapes import Pose, builtin


@pytest.fixture
def agent_args(tmp_path: Path) -> list[str]:
    mission = tmp_path / "m.toml"
    save_mission(
        Mission(Reference(47.0, 8.0, 500.0), builtin("circle", pose=Pose(scale=5.0))), mission
    )
    key = tmp_path / "fleet.key"
    assert main(["keygen", "-o", str(key)]) == 0
    link = ["--mavlink", "udpin:127.0.0.1:0", "--key-file", str(key)]
    return ["agent", "--mission", str(mission), *link]


def test_agent_protocol_options_reach_the_drone_core(
    agent_args: list[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: list[AgentConfig] = []

    def fake_run_agent(config: AgentConfig) -> int:
        seen.append(config)
        return 0

    monkeypatch.setattr("encircle.runtime.agent.run_agent", fake_run_agent)
    args = [*agent_args, "--protocol-option", "relay_hops=4", "--protocol-option", "beat_s=1"]
    assert main(args) == 0
    (cfg,) = seen
    assert cfg.protocol_options == (("beat_s", 1.0), ("relay_hops", 4))
    assert core_config_for(cfg).protocol_options == cfg.protocol_options
    assert (
        main([*agent_args, "--protocol", "paper-dynamic", "--protocol-option", "loop_s=0.05"]) == 0
    )
    assert seen[1].protocol_options == (("loop_s", 0.05),)
    assert main(agent_args) == 0 and seen[2].protocol_options == ()


def test_agent_protocol_option_errors_are_one_line(
    agent_args: list[str], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def never(config: AgentConfig) -> int:
        raise AssertionError("started")

    monkeypatch.setattr("encircle.runtime.agent.run_agent", never)
    capsys.readouterr()
    cases = [
        (["relay_hops=1"], "relay_hops: must be an integer in [2, 257], got 1"),
        (["relay_hops=3.0"], "relay_hops: must be an integer"),
        (["beat_s=0"], "beat_s: must be a finite number >= 0.05"),
        (["beat_s=nan"], "beat_s: must be a finite number >= 0.05"),
        (["nope=1"], "nope: not a parameter of protocol 'gossip-rank'"),
        (["relay_hops"], "must be KEY=VALUE"),
        (["beat_s=1", "beat_s=2"], "beat_s: given twice"),
        (["--protocol", "paper-dynamic", "relay_hops=3"], "not a parameter of protocol 'paper"),
    ]
    for options, _ in cases:
        extra: list[str] = []
        for o in options:
            extra += [o] if o.startswith("--") or o == "paper-dynamic" else ["--protocol-option", o]
        assert main([*agent_args, *extra]) == 2, options
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == len(cases)
    for line, (_, words) in zip(err, cases, strict=True):
        assert line.startswith("encircle: error: ") and "--protocol-option" in line
        assert words in line
