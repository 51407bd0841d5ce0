"""The one configuration loader: defaults < TOML file < environment < flags.

Every key is declared once (:mod:`odos.config.parameters` and the sections it composes). A key
can be set as
- TOML: ``[localisation] wheel_radius = 0.05`` in the file given by ``--params-file`` or
  ``ODOS_PARAMS_FILE``;
- environment: ``ODOS_KINEMATICS_WHEEL_RADIUS=0.05`` (``ODOS_<SECTION>_<KEY>``; top-level keys as
  ``ODOS_NS``; Zenoh shorthands ``ODOS_CONNECT``, ``ODOS_LISTEN``, ``ODOS_MODE``,
  ``ODOS_ZENOH_CONFIG``). Lists are comma separated;
- flags: ``--wheel-radius 0.05`` or ``--kinematics.wheel_radius 0.05`` or
  ``-p kinematics.wheel_radius=0.05``.
Unknown keys and invalid values raise :class:`ConfigError` naming the key, before any session
opens.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import re
import tomllib
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import msgspec

from ..errors import ConfigError
from .parameters import ENV_ALIASES, RENAMED, SECTIONS, TOP_LEVEL, Settings

_KNOWN_EXTRA_ENV = {"ODOS_PARAMS_FILE", "ODOS_LOG_LEVEL"}
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
_log = logging.getLogger("odos.config")


@dataclass
class LoadedConfig:
    """Validated settings and, for every key that was set, where its value came from."""

    settings: Settings
    sources: dict[str, str] = field(default_factory=dict)
    #: one line per renamed key that was used under its old name (also logged as a warning)
    deprecations: list[str] = field(default_factory=list)

    def source_of(self, key: str) -> str:
        return self.sources.get(key, "default")


def _field_types(cls) -> dict[str, Any]:
    return {f.name: f.type for f in msgspec.structs.fields(cls)}


def _is_list(tp: Any) -> bool:
    while typing.get_origin(tp) is typing.Annotated:
        tp = typing.get_args(tp)[0]
    return typing.get_origin(tp) is list


def _key_type(key: str) -> Any:
    section, _, name = key.rpartition(".")
    if section and section not in SECTIONS:
        raise ConfigError(f"{key}: unknown section {section!r} (known: {', '.join(SECTIONS)})")
    cls = SECTIONS[section] if section else Settings
    types = _field_types(cls)
    if name not in types or (not section and name not in TOP_LEVEL):
        raise ConfigError(f"{key}: unknown key")
    return types[name]


def all_keys() -> list[str]:
    keys = list(TOP_LEVEL)
    for section, cls in SECTIONS.items():
        keys += [f"{section}.{f.name}" for f in msgspec.structs.fields(cls)]
    return keys


def _env_name(key: str) -> str:
    return f"ODOS_{key.replace('.', '_').upper()}"


def _toml_name(key: str) -> str:
    section, _, name = key.rpartition(".")
    return f"[{section}] {name}" if section else f"{name} (top level)"


def _renamed(key: str, origin: str, notices: list[str]) -> str:
    """A key's current name. An old name (RENAMED) still works, for one release, with a one-line
    notice naming the new key in the form it was given (TOML, environment or flag)."""
    new = RENAMED.get(key)
    if new is None:
        return key
    if origin.startswith("env "):
        old_form, new_form = _env_name(key), _env_name(new)
    elif origin.startswith("flag "):
        old_form, new_form = f"--{key} (or -p {key}=)", f"--{new} (or -p {new}=)"
    else:
        old_form, new_form = f"{_toml_name(key)} in {origin.removeprefix('file ')}", _toml_name(new)
    notice = f"{old_form} is deprecated: use {new_form}; the old name goes in the next release"
    notices.append(notice)
    _log.warning("%s", notice)
    return new


def _from_text(key: str, text: str) -> Any:
    """A value given as text (environment, flag): lists are comma separated."""
    if _is_list(_key_type(key)):
        return [part.strip() for part in text.split(",") if part.strip()]
    return text


def _set(tree: dict, sources: dict, key: str, value: Any, origin: str) -> None:
    """Set one dotted key (checked: an unknown key is an error naming it) and its source."""
    _key_type(key)
    section, _, name = key.rpartition(".")
    (tree.setdefault(section, {}) if section else tree)[name] = value
    sources[key] = origin


def _merge(root: dict, doc: Mapping, sources: dict, origin: str, notices: list[str]) -> None:
    """One TOML document onto the tree; its tables are sections."""
    items = []
    for name, value in doc.items():
        if isinstance(value, Mapping):
            if name not in SECTIONS:
                raise ConfigError(f"{name}: unknown section (known: {', '.join(SECTIONS)})")
            root.setdefault(name, {})
            items += [(f"{name}.{k}", v) for k, v in value.items()]
        else:
            items.append((name, value))
    given = {key for key, _ in items}
    for key, value in items:
        if key in RENAMED:
            key = _renamed(key, origin, notices)
            if key in given:  # the new name, given in the same file too, wins
                continue
        _set(root, sources, key, value, origin)  # an unknown key is an error naming it


def _misspelt_section(var: str, rest: str) -> None:
    """ODOS_LOCALISATON_KR: a section name one typo away is a mistake, not another program's
    variable; it stops with the sections listed (and the variable meant, when there is one)."""
    import difflib

    chunks = rest.split("_")
    for i in range(1, len(chunks)):
        prefix, key = "_".join(chunks[:i]), "_".join(chunks[i:])
        near = difflib.get_close_matches(prefix, list(SECTIONS), n=1, cutoff=0.8)
        if near:
            meant = f"{near[0]}.{key}"
            hint = f"; did you mean {_env_name(meant)}?" if meant in all_keys() else ""
            raise ConfigError(
                f"{var}: no section {prefix!r} (the sections: {', '.join(SECTIONS)}){hint}"
            )


def env_values(
    env: Mapping[str, str], notices: list[str] | None = None
) -> dict[str, tuple[Any, str]]:
    """Dotted key -> (value, the variable it came from) for every ODOS_* variable."""
    notices = [] if notices is None else notices
    lookup = {_env_name(k): k for k in all_keys()}
    lookup.update({_env_name(old): old for old in RENAMED})
    lookup.update({name: f"{s}.{k}" for name, (s, k) in ENV_ALIASES.items()})
    out = {}
    for var, text in env.items():
        if not var.startswith("ODOS_") or var in _KNOWN_EXTRA_ENV:
            continue
        key = lookup.get(var)
        if key is None:
            # a typo in one of odos's own names stops the program; another program's ODOS_*
            # variable (ODOS_HOME, say) is none of odos's business
            rest = var[len("ODOS_") :].lower()
            near = [k for k in all_keys() if k.rpartition(".")[2] == rest]
            if near:
                raise ConfigError(
                    f"{var}: unknown environment variable (no such key); did you "
                    f"mean ODOS_{near[0].replace('.', '_').upper()}?"
                )
            if any(rest.startswith(section + "_") for section in SECTIONS) or rest in TOP_LEVEL:
                raise ConfigError(f"{var}: unknown environment variable (no such key)")
            _misspelt_section(var, rest)
            continue
        if key in RENAMED:
            key = _renamed(key, f"env {var}", notices)
            if _env_name(key) in env:  # the new name, set too, wins
                continue
        out[key] = (_from_text(key, text), f"env {var}")
    return out


def load_config(
    params_file: str | None = None,
    flags: Mapping[str, Any] | None = None,
    env: Mapping[str, str] | None = None,
) -> LoadedConfig:
    """Build the settings. ``flags`` maps dotted keys to values (text or typed)."""
    env = os.environ if env is None else env
    level = env.get("ODOS_LOG_LEVEL", "INFO")
    if level.upper() not in LOG_LEVELS:
        raise ConfigError(f"ODOS_LOG_LEVEL: {level!r} is not one of {', '.join(LOG_LEVELS)}")
    params_file = params_file or env.get("ODOS_PARAMS_FILE") or None
    merged: dict = {}
    sources: dict[str, str] = {}
    notices: list[str] = []
    if params_file:
        try:
            with open(params_file, "rb") as fh:
                doc = tomllib.load(fh)
        except FileNotFoundError:
            raise ConfigError(f"params_file: {params_file!r} does not exist") from None
        except IsADirectoryError:
            raise ConfigError(
                f"params_file: {params_file!r} is a directory, not a TOML file"
            ) from None
        except OSError as exc:
            raise ConfigError(
                f"params_file: {params_file!r} cannot be read ({exc.strerror})"
            ) from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"params_file: {params_file!r} is not valid TOML: {exc}") from None
        _merge(merged, doc, sources, f"file {params_file}", notices)
    for key, (value, where) in env_values(env, notices).items():
        _set(merged, sources, key, value, where)
    flags = flags or {}
    for given, value in flags.items():
        key = _renamed(given, f"flag {given}", notices) if given in RENAMED else given
        if key != given and key in flags:  # the new name, given too, wins
            continue
        _key_type(key)
        value = _from_text(key, value) if isinstance(value, str) else value
        _set(merged, sources, key, value, f"flag {given}")
    try:
        settings = msgspec.convert(merged, Settings, strict=False)
    except msgspec.ValidationError as exc:
        raise ConfigError(_explain(str(exc), merged, sources)) from None
    return LoadedConfig(settings, sources, notices)


def _explain(text: str, merged: dict, sources: dict[str, str]) -> str:
    reason, _, where = text.partition(" - at `$")
    reason = re.sub(r", got `\w+`$", "", reason)  # the value itself is shown below
    where = where.rstrip("`").lstrip(".")
    if reason.startswith("Object contains unknown field"):
        return f"{where + '.' if where else ''}{reason.split('`')[1]}: unknown key"
    key = where.split("[")[0]
    if not where or reason.startswith(f"{where}."):  # a __post_init__ check names its key
        named = reason.split(":", 1)[0]
        return f"{reason} ({sources[named]})" if named in sources else reason
    if reason.startswith("Invalid enum value") and where:
        choices = _choices(key)
        if choices:
            reason = f"{reason} (one of: {', '.join(map(str, choices))})"
    value: Any = merged
    for part in key.split("."):
        value = value.get(part) if isinstance(value, dict) else None
    origin = sources.get(key, "default")
    if _non_finite(value):  # what a range says of an infinity ("<= 5.0") is not the reason
        return f"{key}: must be a finite number, got {value} ({origin})"
    return f"{key}: {reason[:1].lower() + reason[1:]}, got {value!r} ({origin})"


def _non_finite(value: Any) -> bool:
    try:
        return isinstance(value, (str, float)) and not math.isfinite(float(value))
    except ValueError:
        return False


def _choices(key: str) -> tuple:
    """The values a Literal-typed key allows (empty for other types)."""
    try:
        tp = _key_type(key)
    except ConfigError:
        return ()
    while typing.get_origin(tp) is typing.Annotated:
        tp = typing.get_args(tp)[0]
    return typing.get_args(tp) if typing.get_origin(tp) is typing.Literal else ()


# --- command-line flags ------------------------------------------------------------------------


def add_config_arguments(
    parser: argparse.ArgumentParser,
    sections: Sequence[str],
    zenoh: bool = True,
    identity: str = "monitor",
) -> None:
    """The Zenoh flags of the zenoh-python examples, --ns, --params-file and one flag per key of
    the given sections (``--wheel-radius`` and ``--kinematics.wheel_radius``). ``identity``:
    whose credentials ``--secure DIR`` uses (a service: its own; a tool: ``--as``)."""
    if zenoh:
        g = parser.add_argument_group("zenoh")
        g.add_argument(
            "-e",
            "--connect",
            action="append",
            metavar="ENDPOINT",
            help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
        )
        g.add_argument(
            "-l",
            "--listen",
            action="append",
            metavar="ENDPOINT",
            help="endpoint to listen on (repeatable)",
        )
        g.add_argument("-m", "--mode", choices=["client", "peer", "router"], help="session mode")
        g.add_argument("-c", "--config", metavar="FILE", help="a Zenoh JSON5 configuration file")
        g.add_argument(
            "--secure", metavar="DIR", help="connect with the TLS identity made by `odos certs DIR`"
        )
        if identity in ("monitor", "operator"):
            g.add_argument(
                "--as",
                dest="identity",
                choices=["monitor", "operator"],
                default=identity,
                help="the identity of --secure: monitor "
                "(read-only, the default) or operator (also cmd_vel and set_pose)",
            )
        else:
            parser.set_defaults(identity=identity)
    g = parser.add_argument_group("parameters")
    if zenoh:
        g.add_argument("--ns", help="robot namespace (default puzzlebot)")
    g.add_argument("--params-file", metavar="FILE", help="TOML file with every parameter")
    if zenoh:
        g.add_argument(
            "--robot-description",
            dest="param:robot_description",
            metavar="URDF",
            help="URDF file (default: the bundled Puzzlebot)",
        )
    if zenoh and "frames" not in sections:  # a tool: the one frame key it may need
        g.add_argument(
            "--tf-frame-prefix",
            dest="param:frames.tf_frame_prefix",
            metavar="PREFIX",
            help="prefix of this robot's frame ids ('auto': '<ns>/' outside the default namespace)",
        )
    g.add_argument(
        "-p",
        "--param",
        action="append",
        metavar="KEY=VALUE",
        default=[],
        help="set any key, e.g. -p kinematics.wheel_radius=0.0505",
    )
    seen = {"connect", "listen", "mode", "config", "ns"}
    if zenoh and "frames" not in sections:
        seen.add("tf_frame_prefix")
    for old in RENAMED:  # the old names of renamed keys still work, unlisted, for one release
        if "." in old:
            g.add_argument(f"--{old}", dest=f"param:{old}", help=argparse.SUPPRESS)
    for section, f in declared_fields(sections):
        key = f"{section}.{f.name}"
        names = [f"--{key}"]
        short = "--" + f.name.replace("_", "-")
        if f.name not in seen:
            names.insert(0, short)
            seen.add(f.name)
        meta = description_of(f.type)
        g.add_argument(*names, dest=f"param:{key}", metavar="V", help=meta)


def declared_fields(sections: Sequence[str]) -> list[tuple[str, Any]]:
    """(section, field) of what a program declares it reads: whole sections (``"kinematics"``)
    or single keys of a section it otherwise does not read (``"localisation.wheel_angle_wrap"``)."""
    out = []
    for entry in sections:
        section, _, name = entry.partition(".")
        if section not in SECTIONS:
            raise ConfigError(f"{entry}: unknown section {section!r}")
        fields = msgspec.structs.fields(SECTIONS[section])
        picked = [f for f in fields if not name or f.name == name]
        if not picked:
            raise ConfigError(f"{entry}: unknown key")
        out += [(section, f) for f in picked]
    return out


#: The parameters a running service changes live (``odos param set``), by service; every
#: other key is read once at start (the service is restarted with it: odos up -p KEY=VALUE).
LIVE_PARAMETERS: dict[str, tuple[str, ...]] = {
    # the simulator reads its built-in path's speeds at every step
    "encoder_bridge": ("encoder_bridge.linear_speed", "encoder_bridge.angular_speed"),
}


def not_live_reason(service: str, key: str) -> str | None:
    """Why ``key`` of ``service`` cannot be set live, or None when it can."""
    live = LIVE_PARAMETERS.get(service, ())
    if key in live:
        return None
    _key_type(key)  # an unknown key is an error naming it
    which = f"the live ones: {', '.join(live)}" if live else f"{service} has none"
    return (
        f"{key}: read once when {service} starts, so it cannot change live ({which}); "
        f"restart with it: odos up -p {key}=VALUE (or --params-file)"
    )


def with_value(settings: Settings, key: str, text: str) -> Settings:
    """``settings`` with one key changed, validated as the loader validates a file (ConfigError
    naming the key and the value)."""
    tree = msgspec.to_builtins(settings)
    sources: dict[str, str] = {}
    _set(tree, sources, key, _from_text(key, text), "param set")
    try:
        return msgspec.convert(tree, Settings, strict=False)
    except msgspec.ValidationError as exc:
        raise ConfigError(_explain(str(exc), tree, sources)) from None


def declared_parameters(settings: Settings, sections: Sequence[str]) -> dict:
    """The settings a program reads, as builtins: the top-level keys, zenoh, and what it
    declares (what ``odos param list SERVICE`` shows)."""
    tree = msgspec.to_builtins(settings)
    out = {k: tree[k] for k in TOP_LEVEL}
    out["zenoh"] = tree["zenoh"]
    for section, f in declared_fields(sections):
        out.setdefault(section, {})[f.name] = tree[section][f.name]
    return out


def description_of(tp: Any) -> str:
    """The description declared with a key's type (its --help text)."""
    if typing.get_origin(tp) is typing.Annotated:
        for m in typing.get_args(tp)[1:]:
            if isinstance(m, msgspec.Meta) and m.description:
                return m.description
    return ""


def flags_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """Dotted keys set on the command line."""
    flags: dict[str, Any] = {}
    for name in ("connect", "listen"):
        if getattr(args, name, None):
            flags[f"zenoh.{name}"] = list(args.__dict__[name])
    if getattr(args, "mode", None):
        flags["zenoh.mode"] = args.mode
    if getattr(args, "config", None):
        flags["zenoh.config"] = args.config
    if getattr(args, "secure", None):
        if getattr(args, "config", None):
            raise ConfigError("--secure and -c/--config: give one Zenoh configuration")
        flags["zenoh.config"] = os.path.join(args.secure, f"{args.identity}.json5")
    if (
        getattr(args, "ns", None) is not None
    ):  # --ns "" (an unset $ROBOT) is refused, not the default
        flags["ns"] = args.ns
    for item in getattr(args, "param", []) or []:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"-p {item!r}: expected KEY=VALUE")
        flags[key.strip()] = value
    for dest, value in vars(args).items():
        if dest.startswith("param:") and value is not None:
            flags[dest[len("param:") :]] = value
    return flags


def secure_config(directory: str, identity: str, ns: str) -> str:
    """The Zenoh config of ``identity`` in an ``odos certs`` folder: the robot's own
    (``DIR/<ns>/<identity>.json5``, made by ``--robots``) where there is one, else the
    fleet-wide ``DIR/<identity>.json5``."""
    for path in (os.path.join(directory, ns, f"{identity}.json5"), f"{directory}/{identity}.json5"):
        if os.path.isfile(path):
            return os.path.normpath(path)
    raise ConfigError(
        f"--secure {directory}: no {identity}.json5 there (nor in {ns}/); make the "
        f"identities with `odos certs {directory}`"
    )


def config_from_args(args: argparse.Namespace) -> LoadedConfig:
    flags = flags_from_args(args)
    loaded = load_config(getattr(args, "params_file", None), flags)
    if getattr(args, "secure", None):  # the identity's file depends on the robot's namespace
        flags["zenoh.config"] = secure_config(args.secure, args.identity, loaded.settings.ns)
        loaded = load_config(getattr(args, "params_file", None), flags)
    return loaded


def describe(loaded: LoadedConfig) -> list[tuple[str, Any, str]]:
    """(key, value, source) for every key, for `odos config show`."""
    rows = []
    builtins = msgspec.to_builtins(loaded.settings)
    for key in all_keys():
        section, _, name = key.rpartition(".")
        value = builtins[section][name] if section else builtins[name]
        rows.append((key, value, loaded.source_of(key)))
    return rows


class OneLineArgumentParser(argparse.ArgumentParser):
    """Bad arguments give one line that says what to do, not argparse's usage block."""

    def error(self, message: str):  # noqa: D102 (argparse's hook)
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")
