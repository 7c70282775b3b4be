"""The edge loop's config: embedded defaults, overrides, round trip, and errors that name section and key."""

import pytest

from edge_runtime.config import SECTIONS, Config, load_config, to_dict, to_toml
from edge_runtime.errors import EX_CONFIG, ConfigError


def write(tmp_path, text: str):
    path = tmp_path / "coldpick.toml"
    path.write_text(text)
    return path


def test_embedded_defaults_are_the_documented_demo():
    config = load_config()
    assert isinstance(config, Config)
    assert config.source.url == "sim" and config.link.url == "emu" and config.model.path == ""
    assert config.model.threads == 2
    assert config.workspace.x_m == (0.0, 2.4) and config.workspace.y_m == (0.0, 3.2) and config.workspace.z_m == (0.0, 2.2)
    assert config.planner.place_world_m == (0.2, 0.3, 0.6)
    assert config.planner.standoff_m == pytest.approx(0.15)
    assert config.console.enabled is False and config.console.host == "127.0.0.1"
    assert set(to_dict(config)) == set(SECTIONS)


def test_a_file_overrides_single_keys_and_keeps_the_rest(tmp_path):
    config = load_config(write(tmp_path, '[planner]\nattempts = 4\n[source]\nurl = "zed:/dev/video0"\n'))
    assert config.planner.attempts == 4
    assert config.source.url == "zed:/dev/video0"
    assert config.planner.standoff_m == load_config().planner.standoff_m
    assert config.sources[-1].endswith("coldpick.toml")


def test_command_line_overrides_win_over_the_file(tmp_path):
    path = write(tmp_path, '[link]\nurl = "serial:///dev/ttyACM0"\n')
    config = load_config(path, overrides={"link.url": "emu", "source.url": "dir:frames"})
    assert config.link.url == "emu" and config.source.url == "dir:frames"


def test_print_config_round_trips(tmp_path):
    config = load_config(write(tmp_path, "[planner]\nmin_confidence = 0.7\n[workspace]\nx_m = [0.1, 2.0]\n"))
    again = load_config(write(tmp_path, to_toml(config)))
    assert to_dict(again) == to_dict(config)


def test_relative_paths_are_taken_from_the_files_folder(tmp_path):
    config = load_config(write(tmp_path, '[model]\npath = "weights/m.onnx"\n'))
    assert config.model.path == str(tmp_path / "weights" / "m.onnx")


def test_ints_become_floats_where_floats_are_expected(tmp_path):
    config = load_config(write(tmp_path, "[planner]\ntravel_speed_m_s = 1\n"))
    assert config.planner.travel_speed_m_s == 1.0 and isinstance(config.planner.travel_speed_m_s, float)


@pytest.mark.parametrize(
    "text, message",
    [
        ("[planner]\nattempts = 0", "[planner] attempts: expected an integer in 1..10, got 0"),
        ("[planner]\nattempts = 1.5", "[planner] attempts: expected an integer in 1..10, got 1.5"),
        ("[model]\nthreads = true", "[model] threads: expected an integer in 1..64, got True"),
        ("[model]\nconf_threshold = 1.5", "[model] conf_threshold: expected a number in 0..1, got 1.5"),
        ("[source]\nurl = 5", "[source] url: expected a string, got 5"),
        ('[logging]\nlevel = "loud"', "[logging] level: expected one of 'debug', 'info', 'warning', 'error'"),
        ("[workspace]\nx_m = [0.0]", "[workspace] x_m: expected a list of 2 numbers"),
        ("[workspace]\nx_m = [2.0, 1.0]", "[workspace] x_m: expected [low, high] with low < high"),
        ("[planner]\nplace_world_m = [5.0, 0.3, 0.6]", "[planner] place_world_m: [5.0, 0.3, 0.6] lies outside"),
        ("[planner]\nattemps = 2", "[planner] attemps: unknown key; known: min_confidence"),
        ("[plannr]\nattempts = 2", "unknown section [plannr]"),
        ('[source]\nurl = ""', "[source] url: expected a source URL"),
        ("[source]\nreopen_backoff_s = 2.0\nreopen_backoff_max_s = 1.0", "[source] reopen_backoff_max_s: expected >="),
        ("planner = 3", "[planner] must be a table"),
        ("[planner\n", "not valid TOML"),
    ],
)
def test_bad_values_name_the_file_section_and_key(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert message in str(info.value)
    assert str(path) in str(info.value)
    assert info.value.exit_code == EX_CONFIG


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "nope.toml")


def test_replace_is_checked_like_a_file():
    config = load_config()
    assert config.replace("planner", attempts=5).planner.attempts == 5
    with pytest.raises(ConfigError, match=r"\[planner\] attempts"):
        config.replace("planner", attempts=99)


def test_workspace_contains_bounds_inclusive():
    ws = load_config().workspace
    assert ws.contains((0.0, 0.0, 0.0)) and ws.contains((2.4, 3.2, 2.2))
    assert not ws.contains((2.41, 1.0, 1.0)) and not ws.contains((1.0, -0.01, 1.0))


def test_console_keys_beyond_the_loops_own_reach_the_console_and_are_checked_there(tmp_path):
    config = load_config(write(tmp_path, '[console]\nvideo_fps = 5.0\naudit_log = "audit.jsonl"\n'))
    assert config.console.video_fps == 5.0 and config.console.extra["audit_log"] == "audit.jsonl"
    again = load_config(write(tmp_path, to_toml(config)))
    assert again.console == config.console
    with pytest.raises(ConfigError, match=r"coldpick.toml: \[console\] video_fps"):
        load_config(write(tmp_path, "[console]\nvideo_fps = 500.0\n"))
    with pytest.raises(ConfigError, match=r"\[console\] unknown key"):
        load_config(write(tmp_path, "[console]\nvideo_fsp = 5.0\n"))
