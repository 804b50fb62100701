"""The one shard reader gives webdataset's own samples, follows one key rule, and refuses what it cannot read."""

import io
import tarfile

import numpy as np
import pytest
import webdataset as wds

from clutterbench.datasets.reader import decode_field, decode_npy, iter_raw, read_samples, split_name
from clutterbench.datasets.shards import encode_tar


def _webdataset(paths):
    return list(wds.WebDataset([str(p) for p in paths], shardshuffle=False, empty_check=False,
                               nodesplitter=lambda urls: urls).decode())


@pytest.mark.parametrize("kind,stream", [("clutters", "clutters"), ("directions", "graphs"), ("dynamics", "dynamics"),
                                         ("grasps", "grasps")])
def test_samples_equal_webdatasets_decoder_on_every_record_kind(tiny, kind, stream):
    paths = tiny[kind].shards(stream, "train")
    ours, ref = list(read_samples(paths)), _webdataset(paths)
    assert len(ours) == len(ref) > 0
    for a, b in zip(ours, ref):
        assert a["__key__"] == b["__key__"]
        assert set(a) == {k for k in b if not k.startswith("__")} | {"__key__"}
        for k, v in a.items():
            if isinstance(v, np.ndarray):
                assert v.dtype == b[k].dtype and v.shape == b[k].shape and np.array_equal(v, b[k]), k
                assert v.flags.writeable and v.flags.owndata  # a fresh array, not a view of the read buffer
            else:
                assert v == b[k], k


def test_fields_filter_skips_the_other_members(tiny):
    paths = tiny["dynamics"].shards("dynamics", "train")
    only = list(read_samples(paths, fields=["json"]))
    full = list(read_samples(paths))
    assert [s["__key__"] for s in only] == [s["__key__"] for s in full]
    assert all(set(s) == {"__key__", "json"} and s["json"] == f["json"] for s, f in zip(only, full))


def test_the_key_rule_is_the_first_dot_of_the_base_name():
    assert split_name("c000000001_o02.pts_i.npy") == ("c000000001_o02", "pts_i.npy")
    assert split_name("sub/dir/k7.json") == ("sub/dir/k7", "json")
    with pytest.raises(ValueError, match="'nodot'.*<key>.<field>"):
        split_name("nodot")


def test_consecutive_members_form_one_sample_in_order():
    data = encode_tar([("a", {"x.npy": np.arange(3, dtype=np.int16), "json": {"v": 1}}),
                       ("b", {"json": {"v": 2}}), ("c", {"x.npy": np.eye(2)})])
    got = [(k, sorted(f)) for k, f in iter_raw(data)]
    assert got == [("a", ["json", "x.npy"]), ("b", ["json"]), ("c", ["x.npy"])]


@pytest.mark.parametrize("array", [np.arange(12, dtype=np.float32).reshape(3, 4), np.asfortranarray(np.ones((2, 5))),
                                   np.array(3.5), np.zeros((0, 3), np.uint8), np.array([True, False]),
                                   np.arange(6, dtype=">i4")])
def test_npy_decoding_equals_np_load(array):
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    got, ref = decode_npy(buf.getvalue()), np.load(io.BytesIO(buf.getvalue()), allow_pickle=False)
    assert got.dtype == ref.dtype and got.shape == ref.shape and np.array_equal(got, ref)
    assert got.flags.f_contiguous == ref.flags.f_contiguous


def test_bad_payloads_and_extensions_are_refused_in_one_sentence():
    with pytest.raises(ValueError, match="expected the .npy magic"):
        decode_npy(b"not an array at all")
    buf = io.BytesIO()
    np.save(buf, np.zeros(100))
    with pytest.raises(ValueError, match="holds .* data bytes; expected 800"):
        decode_npy(buf.getvalue()[:-8])
    with pytest.raises(ValueError, match="'image.png' must end in .npy or .json"):
        decode_field("image.png", b"")
    buf = io.BytesIO()
    np.save(buf, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError, match="Python objects"):
        decode_npy(buf.getvalue())


def test_a_foreign_tar_with_a_member_without_field_is_refused(tmp_path):
    p = tmp_path / "x.tar"
    with tarfile.open(p, "w") as tar:
        info = tarfile.TarInfo("README")
        info.size = 2
        tar.addfile(info, io.BytesIO(b"hi"))
    with pytest.raises(ValueError, match="'README' has no field"):
        list(iter_raw(p))
