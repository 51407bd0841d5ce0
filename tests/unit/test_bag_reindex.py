"""odos bag reindex on what an outside tester gave it: a complete bag whose metadata.yaml was
lost (a traceback: the file's summary repeats its channels), the folder given as "." (a
traceback and a stale folder), a foreign MCAP with a JSON channel (written, then unreadable)
and a type odos does not know (dropped although its definition was in the file)."""

import json
import shutil
import struct

from conftest import odos_cli

from odos.bag import BagWriter, bag_info, read_bag, reindex_bag

#: the folder of a bag reindexed once: the new bag and the damaged file kept
REINDEXED_ONCE = ["metadata.yaml", "run.mcap", "run.mcap.damaged"]


def odom_bag(path, n=200):
    writer = BagWriter(path)
    for i in range(n):
        writer.write(
            "puzzlebot/odom",
            "nav_msgs/msg/Odometry",
            1_700_000_000_000_000_000 + i * 10**7,
            {"header": {"frame_id": "odom"}, "child_frame_id": "base_footprint"},
        )
    writer.close()


def test_a_bag_that_lost_its_metadata_is_reindexed_here_and_as_dot(tmp_path):
    odom_bag(tmp_path / "run")
    (tmp_path / "run" / "metadata.yaml").unlink()
    done = odos_cli("bag", "reindex", ".", cwd=tmp_path / "run")
    assert done.returncode == 0, done.stderr
    assert "200 messages (the file was complete" in done.stdout
    assert bag_info(tmp_path / "run")["messages"] == 200
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == REINDEXED_ONCE
    # lost again: the first damaged copy is kept, the second numbered
    (tmp_path / "run" / "metadata.yaml").unlink()
    assert odos_cli("bag", "reindex", str(tmp_path / "run")).returncode == 0
    assert (tmp_path / "run" / "run.mcap.damaged.1").exists()
    assert (tmp_path / "run" / "run.mcap.damaged").exists()


def test_a_foreign_mcap_keeps_its_cdr_topics_of_any_type_and_names_what_it_skips(tmp_path):
    from mcap.writer import Writer

    (tmp_path / "fo").mkdir()
    with open(tmp_path / "fo" / "fo.mcap", "wb") as f:
        out = Writer(f)
        out.start(profile="ros2")
        js = out.register_schema(name="geometry_msgs/msg/Twist", encoding="jsonschema", data=b"{}")
        as_json = out.register_channel(topic="/twist", message_encoding="json", schema_id=js)
        foo = out.register_schema(
            name="my_pkg/msg/Foo", encoding="ros2msg", data=b"int32 a\nfloat64 b"
        )
        as_cdr = out.register_channel(topic="/foo", message_encoding="cdr", schema_id=foo)
        for i in range(5):
            out.add_message(as_json, i, json.dumps({"a": i}).encode(), i)
            cdr = (
                b"\x00\x01\x00\x00" + struct.pack("<i", i) + b"\x00" * 4 + struct.pack("<d", i / 2)
            )
            out.add_message(as_cdr, i, cdr, i)
        out.finish()
    shutil.copy(tmp_path / "fo" / "fo.mcap", tmp_path / "original.mcap")
    done = odos_cli("bag", "reindex", str(tmp_path / "fo"))
    assert done.returncode == 0, done.stderr
    assert "/twist: skipped (json encoding, not CDR)" in done.stdout
    got = [(key, kind, data) for key, kind, _, data in read_bag(tmp_path / "fo")]
    assert got == [("foo", "my_pkg/msg/Foo", {"a": i, "b": i / 2}) for i in range(5)]
    damaged = (tmp_path / "fo" / "fo.mcap.damaged").read_bytes()
    assert damaged == (tmp_path / "original.mcap").read_bytes()  # the original, untouched


def test_a_reindex_stopped_while_it_put_its_bag_in_place_is_finished_by_the_next(tmp_path):
    """The last steps of a reindex are renames: the damaged file aside, the new bag in. One
    stopped between them (here the metadata.yaml's move fails: a folder of that name is in
    the way) left the new .mcap in place, the damaged copy aside and the metadata.yaml in
    .odos-reindex; the next reindex took the new .mcap for a damaged one (a second damaged
    copy). Now it finishes what the first began: one damaged copy, the whole bag."""
    odom_bag(tmp_path / "run")
    (tmp_path / "run" / "metadata.yaml").unlink()
    (tmp_path / "run" / "metadata.yaml").mkdir()  # in the way of the last rename
    (tmp_path / "run" / "metadata.yaml" / "x").write_text("")
    try:
        reindex_bag(tmp_path / "run")
    except OSError:
        pass
    else:
        raise AssertionError("the move onto a folder succeeded")
    assert (tmp_path / "run" / ".odos-reindex").is_dir()
    shutil.rmtree(tmp_path / "run" / "metadata.yaml")
    done = odos_cli("bag", "reindex", str(tmp_path / "run"))
    assert done.returncode == 0, done.stderr
    assert "200 messages" in done.stdout
    assert bag_info(tmp_path / "run")["messages"] == 200
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == REINDEXED_ONCE
    assert [m[0] for m in read_bag(tmp_path / "run")] == ["puzzlebot/odom"] * 200
