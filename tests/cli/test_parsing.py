"""The CLI's parser helpers: the campaign setting flags come from the core's declaration.

Every declared setting (`roadload.declared_settings`) is a flag of ``roadload campaign run``
with its help line, unit and default, and nothing else is in that group; a setting declared in
the core gets its flag without an edit in roadload_cli. The helpers live in their own module,
so main.py and service_commands.py do not import each other.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
from pathlib import Path

import pytest

import roadload
from roadload import SettingInfo
from roadload_cli import main as cli_main
from roadload_cli.parsing import (
    SETTINGS_GROUP,
    Parser,
    add_setting_flags,
    setting_flag,
    settings_from_args,
)


def _run_parser() -> argparse.ArgumentParser:
    parser = cli_main.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    campaign = sub.choices["campaign"]
    csub = next(a for a in campaign._actions if isinstance(a, argparse._SubParsersAction))
    run: argparse.ArgumentParser = csub.choices["run"]
    return run


def _group(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    group = next(g for g in parser._action_groups if g.title == SETTINGS_GROUP)
    return list(group._group_actions)


def _shown(default: object, info: SettingInfo) -> str | None:
    if default is None:
        return info.none_means
    if isinstance(default, tuple):
        return (",", " ")[info.kind == "float_pair"].join(map(str, default))
    return str(default)


def test_every_declared_setting_is_a_flag_and_nothing_else() -> None:
    actions = {a.dest: a for a in _group(_run_parser())}
    declared = roadload.declared_settings()
    assert list(actions) == [s.name for s in declared]
    for s in declared:
        action = actions[s.name]
        assert action.option_strings == [setting_flag(s.name)]
        assert action.default is None  # not given: the library's default
        assert action.help is not None
        text = action.help.replace("%%", "%")
        assert text.startswith(s.info.described()), s.name
        assert text.endswith(f"[{_shown(s.default, s.info)}]"), (s.name, text)
        if s.info.kind == "choice":
            assert tuple(action.choices or ()) == s.info.choices


def test_help_shows_every_flag_with_its_default(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli_main.main(["campaign", "run", "--help"])
    assert exc.value.code == 0
    out = " ".join(capsys.readouterr().out.split())  # argparse wraps lines
    for s in roadload.declared_settings():
        assert setting_flag(s.name) in out
        assert s.info.help in out, s.name


def test_no_flag_gives_the_library_defaults() -> None:
    args = _run_parser().parse_args(["--out", "r.json"])
    assert settings_from_args(args) == roadload.CampaignSettings()


def test_a_setting_declared_in_the_core_gets_its_flag() -> None:
    # What the study issue will do: declare a field with its SettingInfo, nothing else.
    @dataclasses.dataclass(frozen=True)
    class Extended(roadload.CampaignSettings):
        road_grip: float = dataclasses.field(
            default=0.7,
            metadata={
                roadload.SETTING_INFO_KEY: SettingInfo(
                    "tyre-road grip", "float", unit="mu", gt=0, le=1
                )
            },
        )

    parser = Parser(prog="toy")
    add_setting_flags(parser, Extended)
    grip = next(a for a in _group(parser) if a.dest == "road_grip")
    assert grip.option_strings == ["--road-grip"] and grip.help == "tyre-road grip, mu [0.7]"
    settings = settings_from_args(parser.parse_args(["--road-grip", "0.5"]), Extended)
    assert isinstance(settings, Extended) and settings.road_grip == 0.5
    with pytest.raises(roadload.SettingsError, match="road_grip"):
        settings_from_args(parser.parse_args(["--road-grip", "2"]), Extended)


def test_main_and_service_commands_do_not_import_each_other() -> None:
    cli = Path(cli_main.__file__).parent

    def imported(module: str) -> set[str]:
        tree = ast.parse((cli / f"{module}.py").read_text(encoding="utf-8"))
        names = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                names.add(node.module)
            elif isinstance(node, ast.Import):
                names.update(a.name for a in node.names)
        return names

    assert "roadload_cli.main" not in imported("service_commands")
    assert "roadload_cli.main" not in imported("parsing")
    assert "roadload_cli.service_commands" not in imported("parsing")
    assert "roadload_cli.parsing" in imported("main") & imported("service_commands")
