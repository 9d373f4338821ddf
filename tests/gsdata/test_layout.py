from __future__ import annotations

import pytest

from gsdata.errors import GsdataError
from gsdata.layout import Layout


def test_paths_are_derived_from_the_root(tmp_path):
    layout = Layout(tmp_path)
    assert layout.image("S4", "SX3", "222", 7).relative_to(tmp_path).as_posix() == \
        "subjects/S4/sequences/SX3/images/222/00007.jpg"
    assert layout.image("S4", "SX3", "222", 7, downscale=4).parent.parent.name == "images_ds4"
    assert layout.cameras_file("S4").relative_to(tmp_path).as_posix() == "subjects/S4/calibration/cameras.json"
    assert layout.report("matte", "S4", "SX3", "222").name == "S4__SX3__222.json"
    assert layout.report("release").name == "all.json"
    assert layout.relative(layout.flame_param("S4", "SX3",
                                              12)) == "subjects/S4/sequences/SX3/tracking/flame_param/00012.npz"


@pytest.mark.parametrize("bad", ["", "..", "../x", "a/b", ".hidden", "x" * 200, "sp ace"])
def test_unsafe_ids_are_refused(tmp_path, bad):
    with pytest.raises(GsdataError, match="invalid subject id"):
        Layout(tmp_path).subject_dir(bad)


def test_enumeration_lists_present_subjects_and_sequences(tmp_path):
    layout = Layout(tmp_path)
    assert layout.subjects() == []
    for s, q in [("S2", "B"), ("S1", "A"), ("S1", "C")]:
        layout.sequence_dir(s, q).mkdir(parents=True)
    assert layout.subjects() == ["S1", "S2"]
    assert layout.sequences("S1") == ["A", "C"]


def test_downscale_must_be_known(tmp_path):
    with pytest.raises(ValueError, match="downscale"):
        Layout(tmp_path).images_dir("S", "Q", "C", downscale=3)
