"""rosbag2 bags in MCAP with ROS 2 CDR payloads, through rosbags: what ros2 bag, Foxglove and evo
open. Topics are the Zenoh keys with a leading '/' (puzzlebot/odom -> /puzzlebot/odom).

odos_msgs/msg/WheelEncoders has no ROS counterpart; its definition is registered here and stored
in the bag, absent readings written as NaN (and has_ticks false).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import struct
import time
from collections.abc import Iterator
from pathlib import Path

from ..errors import OdosError
from ..files import replacing
from ..ros2 import QosProfile, qos_of_topic
from ..ros2.cdr import from_ros, to_ros, typestore


def rosbag2_qos(qos: QosProfile):
    """The offered QoS profile rosbag2 stores per topic (``ros2 bag play`` re-offers it, so a
    transient-local /tf_static is latched for RViz)."""
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    infinite = QosTime(2147483647, 4294967295)
    return Qos(
        QosHistory.KEEP_LAST,
        qos.depth,
        QosReliability.RELIABLE if qos.reliable else QosReliability.BEST_EFFORT,
        QosDurability.TRANSIENT_LOCAL if qos.transient_local else QosDurability.VOLATILE,
        infinite,
        infinite,
        QosLiveliness.AUTOMATIC,
        infinite,
        False,
    )


class BagError(OdosError, ValueError):
    """A bag that cannot be read or written; the message names the file."""


#: s of a recording at most in memory (BagWriter.flush): one chunk a second costs nothing here
FLUSH_PERIOD_S = 1.0


class BagWriter:
    """Write messages (plain dicts) into a new rosbag2 MCAP bag folder."""

    def __init__(self, path: str | Path):
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path}: already exists (rosbag2 writes a new folder)")
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        try:
            self._writer.open()
        except Exception as exc:  # rosbags: a folder it cannot create
            raise BagError(f"{self.path}: cannot create the bag ({exc})") from None
        self._connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        #: s between chunks pushed to the disk (see flush)
        self.flush_period = FLUSH_PERIOD_S
        self._flushed = time.monotonic()

    def write(self, key: str, typename: str, stamp_ns: int, data: dict) -> None:
        """A plain dict of a native key (topic ``/key``, the QoS odos offers it with)."""
        store = typestore()
        if typename not in store.types:
            raise BagError(f"{key}: type {typename!r} has no ROS 2 definition")
        payload = store.serialize_cdr(to_ros(typename, data), typename)
        self.write_cdr("/" + key, typename, stamp_ns, payload, qos_of_topic(key))

    def write_cdr(
        self, topic: str, typename: str, stamp_ns: int, payload: bytes, qos: QosProfile
    ) -> None:
        """A CDR sample as it came off the wire (rmw_zenoh, a bridge), under its ROS name."""
        store = typestore()
        if typename not in store.types:
            raise BagError(f"{topic}: type {typename!r} has no ROS 2 definition")
        conn = self._connections.get(topic)
        if conn is None:
            conn = self._connections[topic] = self._writer.add_connection(
                topic,
                typename,
                typestore=store,
                offered_qos_profiles=[rosbag2_qos(qos)],
            )
        self._writer.write(conn, stamp_ns, payload)
        key = topic.lstrip("/")
        self.counts[key] = self.counts.get(key, 0) + 1
        self.flush_if_due()

    def flush_if_due(self) -> None:
        """flush, once flush_period has passed since the last (a recorder calls this while
        nothing arrives, too)."""
        if self._writer is not None and time.monotonic() - self._flushed >= self.flush_period:
            self.flush()

    def flush(self) -> None:
        """End the chunk being written and push it to the disk: what a kill -9 or a power
        cut then loses is what came after (``odos bag reindex`` gets the rest back). rosbags
        itself ends a chunk at 1 MiB only, and keeps the file's buffer: a recording of odom
        and tf at 50 Hz had 20 s in memory, a short one all of it (a 0-byte file)."""
        self._flushed = time.monotonic()
        storage = getattr(self._writer, "storage", None)
        chunk = getattr(storage, "chunk", None)
        if chunk is None or not chunk.msgs:  # another storage, or nothing since the last
            return
        storage.close_chunk()
        storage.bio.flush()
        os.fsync(storage.bio.fileno())

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def abandon(self) -> None:
        """Close and remove the bag folder this writer created (a failed or empty recording)."""
        import shutil

        try:
            self.close()
        except Exception:  # a half-written bag may not close cleanly; it goes either way
            self._writer = None
        shutil.rmtree(self.path, ignore_errors=True)


def bag_info(path: str | Path) -> dict:
    """What ``ros2 bag info`` shows: duration, start and end (ns), message count, and per topic
    its type, count and offered QoS (durability, reliability, depth)."""
    from rosbags.rosbag2 import Reader

    path = Path(path)
    if path.suffix == ".mcap" and path.is_file():
        path = path.parent
    if not (path / "metadata.yaml").exists():
        raise BagError(f"{path}: not a rosbag2 bag folder (no metadata.yaml){_reindex_hint(path)}")
    try:
        return _bag_info(Reader, path)
    except Exception as exc:  # rosbags raises its own types (and struct/KeyErrors) for bad bags
        raise _unreadable(path, exc) from None


def reindex_bag(path: str | Path) -> dict:
    """What ``ros2 bag reindex`` is for: a bag whose recorder was killed (kill -9, the power
    cut, the OOM killer) has no metadata.yaml, and its .mcap no summary and no end; rosbags
    reads neither; a bag whose metadata.yaml was lost is the same. Every message of the chunks
    that reached the disk is written into the bag again, with its topic, type (its recorded
    definition) and offered QoS, and a metadata.yaml; the damaged file is kept beside it as
    ``<name>.mcap.damaged`` (numbered if one is there). Returns {path, messages, topics (name
    -> count), skipped (topic -> why), cut (the file ended inside a record), complete (it had
    its end: only the metadata.yaml was lost)}."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.errors import WriterError

    path = Path(path).absolute()
    if path.suffix == ".mcap" and path.is_file():
        path = path.parent
    tmp = path / REINDEX_DIR  # this command's own: a stale one is a killed reindex's
    if (tmp / REINDEXED).is_file():  # killed while it put its finished bag in place
        return _put_in_place(path, tmp, _read_marker(path, tmp))
    files = sorted(path.glob("*.mcap")) if path.is_dir() else []
    if not files:
        raise BagError(f"{path}: no .mcap file to reindex (a bag folder odos record wrote)")
    if (path / "metadata.yaml").exists():
        try:
            bag_info(path)
        except BagError:
            pass  # a metadata.yaml, but the bag does not read: reindexed as one without
        else:
            shutil.rmtree(tmp, ignore_errors=True)  # a reindex killed in its last cleanup
            raise BagError(f"{path}: readable already (odos bag info {path}): nothing to reindex")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    writer = Writer(tmp / path.name, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    try:
        counts, skipped, cut, ended = _copy_messages(files, writer)
        writer.close()
    except BaseException as exc:
        with contextlib.suppress(Exception):
            writer.close()
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(exc, WriterError):
            raise BagError(f"{path}: cannot reindex ({exc})") from None
        raise
    if not counts:
        shutil.rmtree(tmp, ignore_errors=True)
        raise BagError(f"{path}: no complete message in {', '.join(f.name for f in files)}")
    result = {
        "path": str(path),
        "messages": sum(counts.values()),
        "topics": counts,
        "skipped": skipped,
        "cut": cut,
        "complete": ended == len(files),  # every file: only the metadata.yaml was lost
        "originals": [file.name for file in files],
        "bag_dir": path.name,  # the folder may be renamed before a resumed run
        "parts": sorted(part.name for part in (tmp / path.name).iterdir()),
    }
    with replacing(tmp / REINDEXED) as out:  # from here on a killed run is finished, not lost
        out.write(json.dumps(result).encode())
    return _put_in_place(path, tmp, result)


def _copy_messages(files: list[Path], writer) -> tuple[dict[str, int], dict[str, str], bool, int]:
    """Every message of ``files`` that can be read written through ``writer`` (rosbags'),
    record by record up to where each file ends: (messages per topic, skipped topics and
    why, whether a file ended inside a record, how many files had their end)."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, DataEnd, Footer, Message, Schema
    from mcap.stream_reader import StreamReader
    from rosbags.rosbag2.metadata import parse_qos
    from rosbags.typesys import get_types_from_msg

    store = typestore()
    connections: dict[tuple[str, str], object] = {}  # (topic, type) -> the new bag's
    counts: dict[str, int] = {}
    skipped: dict[str, str] = {}
    cut = False
    ended = 0  # files that had their end (a summary, a footer)

    def connection(channel: Channel, schema: Schema | None):
        """The new bag's connection of a recorded channel, or None (said in ``skipped``)."""
        if schema is None or channel.message_encoding != "cdr":
            skipped[channel.topic] = f"{channel.message_encoding or 'no'} encoding, not CDR"
            return None
        key = (channel.topic, schema.name)
        if key in connections:
            return connections[key]
        text = schema.data.decode(errors="replace")
        if schema.name not in store.types:
            if schema.encoding != "ros2msg":
                skipped[channel.topic] = f"{schema.name}: a {schema.encoding} definition"
                return None
            try:
                store.register(get_types_from_msg(text, schema.name))
            except Exception as exc:  # rosbags raises its own types for a bad definition
                skipped[channel.topic] = f"{schema.name}: its definition does not parse ({exc})"
                return None
        qos = parse_qos(channel.metadata.get("offered_qos_profiles", ""))
        connections[key] = writer.add_connection(
            channel.topic,
            schema.name,
            msgdef=text if schema.encoding == "ros2msg" else None,
            rihs01=store.hash_rihs01(schema.name),
            typestore=store,
            serialization_format="cdr",
            offered_qos_profiles=qos,
        )
        return connections[key]

    for file in files:
        schemas: dict[int, Schema] = {}
        channels: dict[int, object] = {}  # this file's channel id -> connection or None
        with open(file, "rb") as stream:
            records = StreamReader(stream).records
            while True:
                before = stream.tell()
                try:
                    record = next(records)
                except StopIteration:
                    break
                except (McapError, EOFError, ValueError, struct.error):
                    stream.seek(0, 2)
                    cut = cut or stream.tell() > before  # a record begun, not ended
                    break
                if isinstance(record, (DataEnd, Footer)):
                    ended += 1  # the summary repeats the schemas and channels
                    break
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel) and record.id not in channels:
                    channels[record.id] = connection(record, schemas.get(record.schema_id))
                elif isinstance(record, Message) and channels.get(record.channel_id):
                    conn = channels[record.channel_id]
                    writer.write(conn, record.log_time, record.data)
                    counts[conn.topic] = counts.get(conn.topic, 0) + 1
    return counts, skipped, cut, ended


#: the folder in a bag where reindex writes the new bag before it puts it in place
REINDEX_DIR = ".odos-reindex"
#: written in REINDEX_DIR once the new bag there is complete: what a killed reindex left to do
#: is then only putting it in place (a kill between the two renames left the folder with the
#: damaged copy, the new bag hidden in .odos-reindex, and no .mcap to reindex)
REINDEXED = "reindexed.json"
#: written in REINDEX_DIR once every damaged original is renamed aside: from then on a file
#: under a new part's name is that part, moved in already
ORIGINALS_ASIDE = "originals-aside"


def _read_marker(path: Path, tmp: Path) -> dict:
    try:
        result = json.loads((tmp / REINDEXED).read_text())
        names = [result["bag_dir"], *result["originals"], *result["parts"]]
        if not all(isinstance(name, str) and "/" not in name for name in names):
            raise TypeError("not file names")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise BagError(
            f"{path}: {tmp / REINDEXED} of a stopped reindex does not read ({exc}); "
            f"remove {tmp} and run odos bag reindex again"
        ) from None
    return result


def _put_in_place(path: Path, tmp: Path, result: dict) -> dict:
    """The damaged originals renamed aside, then the new bag's parts moved in (its .mcap
    before its metadata.yaml: the bag reads only once all of it is there). Each step is a
    rename and the two phases are marked, so it can be done again after a kill. Nothing is
    renamed unless the new bag is all there."""
    new = tmp / result["bag_dir"]
    parts, aside = result["parts"], (tmp / ORIGINALS_ASIDE).exists()
    missing = [
        name
        for name in parts
        if not (new / name).is_file() and not (aside and (path / name).is_file())
    ]
    if missing:
        raise BagError(
            f"{path}: the new bag of a stopped reindex lacks {', '.join(missing)} in {new}: "
            + ("the damaged files are kept as *.damaged; " if aside else "nothing changed; ")
            + f"remove {tmp} and run odos bag reindex again"
        )
    if not aside:
        for name in result["originals"]:
            file = path / name
            if not file.exists():
                continue  # renamed aside before the kill
            kept, n = file.with_name(file.name + ".damaged"), 1  # never overwritten: numbered
            while kept.exists():
                kept, n = file.with_name(f"{file.name}.damaged.{n}"), n + 1
            file.rename(kept)
        (tmp / ORIGINALS_ASIDE).touch()
    for name in sorted(parts, key=lambda name: name == "metadata.yaml"):
        if (new / name).exists():
            (new / name).rename(path / name)
    shutil.rmtree(tmp, ignore_errors=True)
    result = {k: v for k, v in result.items() if k not in ("originals", "parts", "bag_dir")}
    return {**result, "path": str(path)}  # where the bag is now


def _unreadable(path: Path, exc: Exception) -> BagError:
    """A bag rosbags cannot read, in one line (its message may run over several)."""
    reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
    return BagError(f"{path}: cannot read the bag ({reason}){_reindex_hint(path)}")


def _reindex_hint(path: Path) -> str:
    """What to do with a bag folder that holds an .mcap but does not read: most often a
    recording that was killed (see reindex_bag)."""
    folder = path.parent if path.suffix == ".mcap" else path
    if (folder / REINDEX_DIR / REINDEXED).is_file():
        return f"; a reindex of it was stopped: `odos bag reindex {folder}` finishes it"
    if folder.is_dir() and any(folder.glob("*.mcap")):
        return f"; a recording that was killed? `odos bag reindex {folder}` gets it back"
    return ""


def _bag_info(Reader, path: Path) -> dict:  # noqa: N803 (rosbags' class, imported lazily)
    with Reader(path) as reader:
        topics = []
        for conn in reader.connections:
            qos = [
                {
                    "durability": q.durability.name.lower(),
                    "reliability": q.reliability.name.lower(),
                    "depth": q.depth,
                }
                for q in getattr(conn.ext, "offered_qos_profiles", [])
            ]
            topics.append(
                {
                    "topic": conn.topic,
                    "type": conn.msgtype,
                    "count": conn.msgcount,
                    "serialization": conn.ext.serialization_format,
                    "qos": qos,
                }
            )
        return {
            "path": str(path),
            "duration_ns": reader.duration,
            "start_ns": reader.start_time,
            "end_ns": reader.end_time,
            "messages": reader.message_count,
            "storage": "mcap" if any(path.glob("*.mcap")) else "sqlite3",
            "topics": sorted(topics, key=lambda t: t["topic"]),
        }


def read_bag(path: str | Path) -> Iterator[tuple[str, str, int, dict]]:
    """(key, ROS type, log time ns, plain dict) for every message, in time order."""
    from rosbags.highlevel import AnyReader

    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such bag")
    store = typestore()
    try:
        with AnyReader([path], default_typestore=store) as reader:
            for conn, t_ns, raw in reader.messages():
                msg = reader.deserialize(raw, conn.msgtype)
                yield conn.topic.lstrip("/"), conn.msgtype, t_ns, from_ros(msg)
    except BagError:
        raise
    except Exception as exc:  # rosbags raises its own types (and struct/KeyErrors) for bad bags
        raise _unreadable(path, exc) from None


def read_imu_bag(path: str | Path, topic: str = ""):
    """The yaw rates of a bag's sensor_msgs/Imu messages (``topic``, or the only Imu topic), by
    their header stamps, as an ImuLog."""
    import numpy as np

    from ..trajectory import ImuLog

    stamps, rates, topics = [], [], set()
    for key, typename, _, data in read_bag(path):
        if typename != "sensor_msgs/msg/Imu" or (topic and key != topic.lstrip("/")):
            continue
        topics.add(key)
        stamp = data["header"]["stamp"]
        stamps.append(stamp["sec"] + stamp["nanosec"] * 1e-9)
        rates.append(data["angular_velocity"]["z"])
    if not stamps:
        on = f" on {topic}" if topic else ""
        raise BagError(f"{path}: no sensor_msgs/msg/Imu messages{on}")
    if len(topics) > 1:
        raise BagError(
            f"{path}: Imu on {', '.join(sorted(topics))}: one gyro, one topic (keep one "
            f"with ros2 bag convert)"
        )
    order = np.argsort(stamps, kind="stable")
    return ImuLog(np.asarray(stamps)[order], np.asarray(rates)[order])
