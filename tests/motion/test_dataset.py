import json

import numpy as np
import pytest

from tennislab.errors import UserError
from tennislab.motion.clip import Contact
from tennislab.motion.dataset import MANIFEST_NAME, load_dataset, write_dataset


def test_dataset_round_trip_keeps_entries_and_clips(tmp_path, make_clip):
    clips = [make_clip(0), make_clip(1, frames=25, handedness="left", backhand="two", meta={"name": "rally a"})]
    clips[1].contacts.append(Contact(frame=3, stroke="serve"))
    written = write_dataset(tmp_path / "ds", iter(clips), info={"seed": 7})
    ds = load_dataset(tmp_path / "ds")
    assert ds.entries == written.entries
    assert ds.info == {"seed": 7}
    assert [e.style for e in ds.entries] == ["rh2", "lh2"]
    assert ds.entries[1].file.endswith("_rally_a.npz")
    assert ds.shots() == {"forehand": 2, "serve": 1}
    assert ds.duration_s == pytest.approx((40 + 25) / 30)
    np.testing.assert_array_equal(ds.clip(1).rotations, clips[1].rotations)
    assert len(ds.select(style="lh2")) == 1


@pytest.mark.parametrize(
    "manifest, message",
    [("{not json", "not a readable"), ('{"dataset_version": 99, "clips": []}', "version 99"),
     ('{"dataset_version": 1, "clips": [{"file": "x.npz"}]}', "damaged")],
)
def test_bad_manifest_is_a_user_error(tmp_path, manifest, message):
    (tmp_path / MANIFEST_NAME).write_text(manifest)
    with pytest.raises(UserError, match=message):
        load_dataset(tmp_path)


def test_missing_clip_file_is_a_user_error(tmp_path, make_clip):
    write_dataset(tmp_path, [make_clip()])
    entry = json.loads((tmp_path / MANIFEST_NAME).read_text())["clips"][0]["file"]
    (tmp_path / entry).unlink()
    with pytest.raises(UserError, match="missing"):
        load_dataset(tmp_path)
    with pytest.raises(UserError, match="no motion dataset"):
        load_dataset(tmp_path / "nowhere")
    with pytest.raises(UserError, match="not empty"):
        write_dataset(tmp_path, [make_clip()])


def test_a_failed_write_leaves_nothing_behind(tmp_path, make_clip):
    def clips():
        yield make_clip(0)
        raise UserError("source went away")

    with pytest.raises(UserError, match="went away"):
        write_dataset(tmp_path / "ds", clips())
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "empty").mkdir()
    assert len(write_dataset(tmp_path / "empty", [make_clip()])) == 1  # an empty folder is fine
