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
            "kinematics.wheel_radius: expected `float` > 0",
        ),
        ({"ODOS_WHEEL_RADIUS": "1"}, {}, "", "ODOS_WHEEL_RADIUS: unknown environment variable"),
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
    s = load_config(env={"ODOS_NS": "robot1", "ODOS_TF_FRAME_PREFIX": ""}).settings
    assert s.frame("odom") == "odom"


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
