import pytest

from odos.config import ConfigError, describe, load_config


def test_layers_flags_beat_environment_beat_file(tmp_path):
    f = tmp_path / "odos.toml"
    f.write_text(
        'ns = "robot7"\n[kinematics]\nwheel_radius = 0.0505\nwheel_separation = 0.183\n'
        "[localisation]\nkr = 0.002\n"
    )
    loaded = load_config(
        str(f),
        flags={"localisation.kr": "0.005"},
        env={
            "ODOS_KINEMATICS_WHEEL_SEPARATION": "0.1875",
            "ODOS_CONNECT": "tcp/127.0.0.1:1,tcp/127.0.0.1:2",
        },
    )
    s = loaded.settings
    assert s.ns == "robot7" and s.kinematics.wheel_radius == 0.0505
    assert s.kinematics.wheel_separation == 0.1875
    assert s.localisation.kr == 0.005
    assert s.zenoh.connect == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]
    assert loaded.source_of("kinematics.wheel_radius") == f"file {f}"
    assert loaded.source_of("kinematics.wheel_separation") == "env ODOS_KINEMATICS_WHEEL_SEPARATION"
    assert loaded.source_of("localisation.kr") == "flag localisation.kr"
    assert loaded.source_of("localisation.kl") == "default"
    rows = {k: (v, src) for k, v, src in describe(loaded)}
    assert rows["ns"] == ("robot7", f"file {f}")
    assert rows["kinematics.ticks_per_revolution"] == (1632, "default")


@pytest.mark.parametrize(
    "env,flags,file,message",
    [
        (
            {"ODOS_KINEMATICS_WHEEL_RADIUS": "-1"},
            {},
            "",
            "kinematics.wheel_radius: expected `float` >= 0.001",
        ),
        ({"ODOS_WHEEL_RADIUS": "1"}, {}, "", "ODOS_WHEEL_RADIUS: unknown environment variable"),
        # the square's sides a nanosecond long: the simulated robot only turned (a tester's)
        ({}, {"encoder_bridge.linear_speed": "1e9"}, "", "encoder_bridge.linear_speed: expected"),
        ({}, {"localisation.integration_method": "rk4"}, "", "localisation.integration_method"),
        ({}, {"kinematics.wheel_radiu": "1"}, "", "kinematics.wheel_radiu: unknown key"),
        ({}, {"encoder_bridge.source": "replay"}, "", "encoder_bridge.replay_file: required"),
        ({}, {}, "[localisation]\nwheel_radius = 0.05\n", "localisation.wheel_radius: unknown key"),
        ({}, {}, "[odometry]\nx = 1\n", "odometry: unknown section"),
        (
            {},
            {},
            "[kinematics]\nticks_per_revolution = 'many'\n",
            "kinematics.ticks_per_revolution: expected `float`, got 'many'",
        ),
        ({}, {}, "not = toml = at all", "is not valid TOML"),
        # an outside tester's: each started, and broke later (a traceback in the bridge's info
        # reply; tf_tree refusing every odom as a self-loop)
        (
            {},
            {"encoder_bridge.initial_ticks_right": "99999999999999999999"},
            "",
            "encoder_bridge.initial_ticks_right: expected `int` <= 9007199254740992",
        ),
        (
            {},
            {"frames.odom_frame_id": "base_footprint"},
            "",
            "frames.base_frame_id: 'base_footprint' is frames.odom_frame_id too",
        ),
        ({}, {"frames.map_frame_id": "odom"}, "", "frames.odom_frame_id: 'odom' is frames.map_"),
        ({}, {"ns": ""}, "", "ns: expected `str` matching regex"),
    ],
)
def test_invalid_configuration_names_the_key(tmp_path, env, flags, file, message):
    path = ""
    if file:
        path = str(tmp_path / "bad.toml")
        (tmp_path / "bad.toml").write_text(file)
    with pytest.raises(ConfigError) as exc:
        load_config(path or None, flags=flags, env=env)
    assert message in str(exc.value)


def test_frame_prefix_follows_the_namespace():
    assert load_config(env={}).settings.frame("odom") == "odom"
    s = load_config(env={"ODOS_NS": "robot1"}).settings
    assert s.frame("odom") == "robot1/odom" and s.frame("map") == "map"
    s = load_config(env={"ODOS_NS": "robot1", "ODOS_FRAMES_TF_FRAME_PREFIX": ""}).settings
    assert s.frame("odom") == "odom"


#: Every renamed key, its new name, and a value that is not the default.
RENAMED_CASES = [
    ("tf_frame_prefix", "frames.tf_frame_prefix", "r7/"),
    ("tf_tree.map_frame_id", "frames.map_frame_id", "world"),
    ("localisation.odom_frame_id", "frames.odom_frame_id", "odom_x"),
    ("localisation.base_frame_id", "frames.base_frame_id", "base_x"),
    ("localisation.imu_frame_id", "frames.imu_frame_id", "imu_x"),
]


def _frames_value(settings, new):
    return getattr(settings.frames, new.partition(".")[2])


@pytest.mark.parametrize("old,new,value", RENAMED_CASES)
def test_a_renamed_frame_key_works_under_its_old_name_with_one_notice_naming_the_new(
    tmp_path, old, new, value
):
    section, _, name = old.rpartition(".")
    f = tmp_path / "old.toml"
    f.write_text(f'[{section}]\n{name} = "{value}"\n' if section else f'{name} = "{value}"\n')
    var = "ODOS_" + old.replace(".", "_").upper()
    forms = {
        "toml": (load_config(str(f), env={}), f"use [frames] {new.partition('.')[2]}"),
        "env": (load_config(env={var: value}), "use ODOS_" + new.replace(".", "_").upper()),
        "flag": (load_config(flags={old: value}, env={}), f"use --{new} (or -p {new}=)"),
    }
    for form, (loaded, advice) in forms.items():
        assert _frames_value(loaded.settings, new) == value, form
        assert len(loaded.deprecations) == 1, (form, loaded.deprecations)
        notice = loaded.deprecations[0]
        assert "\n" not in notice and "deprecated" in notice and advice in notice, (form, notice)
    # the new name, given in the same layer as the old, wins
    f.write_text(f.read_text() + f'[frames]\n{new.partition(".")[2]} = "new"\n')
    assert _frames_value(load_config(str(f), env={}).settings, new) == "new"
    both = {var: value, "ODOS_" + new.replace(".", "_").upper(): "new"}
    assert _frames_value(load_config(env=both).settings, new) == "new"
    assert _frames_value(load_config(flags={old: value, new: "new"}, env={}).settings, new) == "new"


def test_the_old_frame_flags_still_parse(capsys):
    import argparse

    from odos.config import add_config_arguments, config_from_args

    parser = argparse.ArgumentParser()
    add_config_arguments(parser, ["frames", "tf_tree"])
    args = parser.parse_args(["--localisation.odom_frame_id", "o2", "--tf-frame-prefix", "r/"])
    loaded = config_from_args(args)
    assert loaded.settings.frames.odom_frame_id == "o2"
    assert loaded.settings.frames.tf_frame_prefix == "r/"
    assert loaded.deprecations == [
        "--localisation.odom_frame_id (or -p localisation.odom_frame_id=) is deprecated: use "
        "--frames.odom_frame_id (or -p frames.odom_frame_id=); the old name goes in the next "
        "release"
    ]
    assert "--localisation.odom_frame_id" not in parser.format_help()  # works, not offered


def test_missing_params_file_is_an_error():
    with pytest.raises(ConfigError, match="params_file: '/nonexistent.toml' does not exist"):
        load_config("/nonexistent.toml", env={})


def test_service_flags_cover_top_level_keys(tmp_path):
    import argparse

    from odos.config import add_config_arguments, config_from_args

    parser = argparse.ArgumentParser()
    add_config_arguments(parser, ["kinematics", "tf_tree"])
    urdf = tmp_path / "r.urdf"
    args = parser.parse_args(
        [
            "--robot-description",
            str(urdf),
            "--wheel-radius",
            "0.0503",
            "--tf_tree.cache_time",
            "5",
            "-e",
            "tcp/127.0.0.1:9",
            "--map-to-odom",
            "1,0,0,0,0,0",
        ]
    )
    s = config_from_args(args).settings
    assert s.robot_description == str(urdf) and s.kinematics.wheel_radius == 0.0503
    assert s.tf_tree.cache_time == 5.0 and s.zenoh.connect == ["tcp/127.0.0.1:9"]
    assert s.tf_tree.map_to_odom == [1.0, 0, 0, 0, 0, 0]


@pytest.mark.parametrize("case", ["binary", "directory", "unknown section", "log level"])
def test_bad_configuration_is_one_line_naming_the_key_or_file(tmp_path, case):
    """Cases that once ended in a traceback (issue 12)."""
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\x00\x01\xff")
    kwargs = {
        "binary": dict(params_file=str(binary), env={}),
        "directory": dict(params_file=str(tmp_path), env={}),
        "unknown section": dict(flags={"unknown.key": "1"}, env={}),
        "log level": dict(env={"ODOS_LOG_LEVEL": "bogus"}),
    }[case]
    expected = {
        "binary": "is not valid TOML",
        "directory": "is a directory",
        "unknown section": "unknown.key: unknown section 'unknown'",
        "log level": "ODOS_LOG_LEVEL: 'bogus' is not one of",
    }[case]
    with pytest.raises(ConfigError, match=expected):
        load_config(**kwargs)


def test_another_programs_odos_variable_is_ignored_but_a_typo_of_ours_stops():
    assert load_config(env={"ODOS_HOME": "/x", "ODOS_FOO": "1"}).settings.ns == "puzzlebot"
    with pytest.raises(ConfigError, match="ODOS_KINEMATICS_WHEEL_RADUIS: unknown"):
        load_config(env={"ODOS_KINEMATICS_WHEEL_RADUIS": "0.05"})


def test_an_enum_error_lists_the_choices():
    with pytest.raises(ConfigError, match=r"\(one of: exact, rk2, euler\)"):
        load_config(flags={"localisation.integration_method": "rk4"}, env={})


def test_a_real_gear_ratio_is_accepted_in_every_source(tmp_path):
    """43.7:1 on a 64-count encoder: 2796.8 ticks per wheel revolution, from a file, the
    environment and a flag alike (it was refused as 'expected int')."""
    f = tmp_path / "odos.toml"
    f.write_text("[kinematics]\nticks_per_revolution = 2796.8\n")
    assert load_config(str(f), env={}).settings.kinematics.ticks_per_revolution == 2796.8
    env = {"ODOS_KINEMATICS_TICKS_PER_REVOLUTION": "2796.8"}
    assert load_config(None, env=env).settings.kinematics.ticks_per_revolution == 2796.8
    flags = {"kinematics.ticks_per_revolution": "2796.8"}
    got = load_config(None, env={}, flags=flags).settings.kinematics.ticks_per_revolution
    assert got == 2796.8


#: the one time policy's keys, read by every service that checks a stream's stamps
_CLOCK_KEYS = (
    "localisation.clock_tolerance",
    "localisation.resync_samples",
    "localisation.time_jump_reset",
)

#: What each service reads, and so all its --help offers (besides zenoh and the top-level keys).
SERVICE_SECTIONS = {
    "encoder_bridge": {"kinematics", "frames", "encoder_bridge", "ros2", *_CLOCK_KEYS},
    "localisation": {"kinematics", "frames", "localisation", "encoder_bridge.source", "ros2"},
    "tf_tree": {"frames", "tf_tree", "ros2", *_CLOCK_KEYS, "localisation.max_gap"},
    "joint_states": {"kinematics", "localisation", "joint_states", "ros2"},
    "router": {"router"},
}


@pytest.mark.parametrize("service", sorted(SERVICE_SECTIONS))
def test_a_services_help_offers_only_the_sections_it_reads(service, capsys):
    """``python -m services.<name> --help``, in this process (its main with argv)."""
    import importlib
    import re

    import msgspec

    from odos.config import SECTIONS

    main = importlib.import_module(f"services.{service}.service").main
    with pytest.raises(SystemExit) as exit_:
        main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    dotted = set(re.findall(r"--(\w+)\.(\w+)", out))
    offered = {s for s, _ in dotted}
    declared = SERVICE_SECTIONS[service]
    whole = {d for d in declared if "." not in d}
    assert offered == {d.partition(".")[0] for d in declared}, out
    for section, key in dotted:  # a single declared key brings only itself
        assert section in whole or f"{section}.{key}" in declared, (section, key)
    for section in whole:  # and a declared section every one of its keys
        keys = {f.name for f in msgspec.structs.fields(SECTIONS[section])}
        assert {k for s, k in dotted if s == section} == keys, section
    if service == "tf_tree":
        assert "--kr" not in out and "--slip-gate" not in out
        assert "--gyro-noise-density" not in out and "--odom-frame-id" in out


def test_a_misspelt_section_in_the_environment_stops_with_the_sections_listed():
    import pytest

    from odos.config import ConfigError

    with pytest.raises(ConfigError) as err:
        load_config(env={"ODOS_LOCALISATON_KR": "1"})
    text = str(err.value)
    assert text.startswith("ODOS_LOCALISATON_KR: no section 'localisaton'")
    assert "localisation, encoder_bridge" in text and "did you mean ODOS_LOCALISATION_KR?" in text
    assert load_config(env={"ODOS_HOME": "/x"}).settings.ns == "puzzlebot"  # not odos's


def test_a_frame_id_no_message_can_carry_stops_the_program_naming_its_key():
    """A 300-character odom frame was accepted: localisation published it, and tf_tree and
    joint_states refused every odom (header.frame_id longer than 256): no tf, no joint
    states, nothing said at start. With the robot's prefix counted, it now stops at start."""
    with pytest.raises(ConfigError, match=r"frames.odom_frame_id: .* 300 characters"):
        load_config(flags={"frames.odom_frame_id": "o" * 300}, env={})
    with pytest.raises(ConfigError, match=r"frames.base_frame_id: .* 257 characters"):
        load_config(flags={"frames.base_frame_id": "b" * 250, "ns": "robot1"}, env={})
    settings = load_config(flags={"frames.odom_frame_id": "o" * 256}, env={}).settings
    assert settings.frame(settings.frames.odom_frame_id) == "o" * 256


@pytest.mark.parametrize(
    "flags, said",
    [
        (
            {"localisation.min_dt": "1e9"},
            "localisation.min_dt: 1000000000.0 s is not below localisation.max_gap",
        ),
        ({"localisation.initial_x": "1e300"}, "localisation.initial_x: expected `float` <="),
        ({"localisation.kr": "inf"}, "localisation.kr: must be a finite number, got inf"),
        ({"localisation.clock_tolerance": "inf"}, "localisation.clock_tolerance: must be a"),
    ],
)
def test_a_configuration_that_would_disable_the_odometry_stops_it_before_it_starts(flags, said):
    """min_dt above max_gap refused every sample (no odom, a healthy-looking service); an
    initial pose the state file could not hold, an infinite noise or tolerance (a check
    switched off) were accepted (an outside tester's)."""
    with pytest.raises(ConfigError) as exc:
        load_config(flags=flags, env={})
    assert said in str(exc.value) and "flag" in str(exc.value)


@pytest.mark.parametrize("where", ["a missing folder", "a directory"])
def test_a_state_file_that_can_never_be_written_stops_localisation_before_its_session(
    tmp_path, capsys, where
):
    """Before, the service started and logged a warning every 10 s, counted nowhere (an
    outside tester's); the endpoint here answers nothing, so an exit 2 naming the key (not the
    session's exit 1) shows the check ran before any session."""
    from services.localisation.service import main

    path = tmp_path / "no" / "x.state" if where == "a missing folder" else tmp_path
    with pytest.raises(SystemExit) as exc:
        main(["-e", "tcp/127.0.0.1:1", "-p", f"localisation.state_file={path}"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "localisation.state_file" in err and str(path) in err, err
