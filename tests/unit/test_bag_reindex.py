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


def stopped_reindex(bag):
    """A bag (200 odom) whose reindex stopped while it put the new bag in place: the new
    .mcap moved in, the damaged copy aside, the metadata.yaml still in .odos-reindex (its
    move failed: a folder of that name was in the way, removed afterwards)."""
    odom_bag(bag)
    (bag / "metadata.yaml").unlink()
    (bag / "metadata.yaml").mkdir()  # in the way of the last rename
    (bag / "metadata.yaml" / "x").write_text("")
    try:
        reindex_bag(bag)
    except OSError:
        pass
    else:
        raise AssertionError("the move onto a folder succeeded")
    assert (bag / ".odos-reindex").is_dir()
    shutil.rmtree(bag / "metadata.yaml")


def test_a_reindex_stopped_while_it_put_its_bag_in_place_is_finished_by_the_next(tmp_path):
    """The last steps of a reindex are renames: the damaged file aside, the new bag in. One
    stopped between them (here the metadata.yaml's move fails: a folder of that name is in
    the way) left the new .mcap in place, the damaged copy aside and the metadata.yaml in
    .odos-reindex; the next reindex took the new .mcap for a damaged one (a second damaged
    copy). Now it finishes what the first began: one damaged copy, the whole bag."""
    stopped_reindex(tmp_path / "run")
    done = odos_cli("bag", "reindex", str(tmp_path / "run"))
    assert done.returncode == 0, done.stderr
    assert "200 messages" in done.stdout
    assert bag_info(tmp_path / "run")["messages"] == 200
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == REINDEXED_ONCE
    assert [m[0] for m in read_bag(tmp_path / "run")] == ["puzzlebot/odom"] * 200


def test_a_stopped_reindex_is_finished_in_a_renamed_folder_and_never_trusted_blindly(tmp_path):
    """An outside tester's: the bag folder renamed after a stopped reindex was reported
    reindexed while its new bag was deleted with .odos-reindex (only the damaged copy left);
    a marker whose new bag had lost a part did the same; a marker that does not read was a
    traceback; `odos bag info` did not say what to do."""
    stopped_reindex(tmp_path / "run")
    info = odos_cli("bag", "info", str(tmp_path / "run"))
    assert info.returncode != 0 and "a reindex of it was stopped" in info.stderr, info.stderr
    (tmp_path / "run").rename(tmp_path / "moved")
    done = odos_cli("bag", "reindex", str(tmp_path / "moved"))
    assert done.returncode == 0, done.stderr
    assert f"reindexed {tmp_path / 'moved'}: 200 messages" in done.stdout
    assert bag_info(tmp_path / "moved")["messages"] == 200
    assert sorted(p.name for p in (tmp_path / "moved").iterdir()) == REINDEXED_ONCE

    stopped_reindex(tmp_path / "lost")  # the new bag's metadata.yaml lost from .odos-reindex
    (tmp_path / "lost" / ".odos-reindex" / "lost" / "metadata.yaml").unlink()
    before = sorted(p.name for p in (tmp_path / "lost").iterdir())
    done = odos_cli("bag", "reindex", str(tmp_path / "lost"))
    assert done.returncode != 0 and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "lacks metadata.yaml" in done.stderr and "kept as *.damaged" in done.stderr
    assert sorted(p.name for p in (tmp_path / "lost").iterdir()) == before  # nothing moved

    stopped_reindex(tmp_path / "bad")
    (tmp_path / "bad" / ".odos-reindex" / "reindexed.json").write_text("{bad")
    done = odos_cli("bag", "reindex", str(tmp_path / "bad"))
    assert done.returncode != 0 and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "does not read" in done.stderr and "Traceback" not in done.stderr


def test_a_bag_of_several_files_is_complete_only_if_every_file_is(tmp_path):
    """An outside tester's: three files, the last cut, was reported "the file was complete:
    only its metadata.yaml was lost" (any file's end made the whole bag complete)."""
    for name in ("a", "b", "c"):
        odom_bag(tmp_path / name, n=50)
    (tmp_path / "mc").mkdir()
    for i, name in enumerate("abc"):
        (tmp_path / name / f"{name}.mcap").rename(tmp_path / "mc" / f"mc_{i}.mcap")
    last = tmp_path / "mc" / "mc_2.mcap"
    last.write_bytes(last.read_bytes()[: last.stat().st_size // 2])
    done = odos_cli("bag", "reindex", str(tmp_path / "mc"))
    assert done.returncode == 0, done.stderr
    assert "was complete" not in done.stdout and "ends" in done.stdout, done.stdout
    assert 100 <= bag_info(tmp_path / "mc")["messages"] < 150
    # a reindex that stopped in its very last cleanup left an empty .odos-reindex: removed
    (tmp_path / "mc" / ".odos-reindex").mkdir()
    again = odos_cli("bag", "reindex", str(tmp_path / "mc"))
    assert again.returncode != 0 and "readable already" in again.stderr
    assert not (tmp_path / "mc" / ".odos-reindex").exists()
