"""Item sources, the CUT generators and sequence files."""

import json

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from binpack.envs import PackingEnv
from binpack.envs.cutting import cut_container, cut_sequence, order_pieces
from binpack.envs.datasets import generate_sequences, main
from binpack.envs.items import CutItems, RandomItems, make_item_source
from binpack.envs.sequences import SequenceFileError, load_sequences, save_sequences


def test_rs_draws_from_the_64_types_and_repeats_by_index():
    source = RandomItems(seed=3)
    batch = source.get(torch.arange(2048))
    assert batch.items.shape == (2048, 100, 3)
    assert set(batch.items.unique().tolist()) == {2, 3, 4, 5}
    assert len({tuple(t) for t in batch.items.reshape(-1, 3).tolist()}) == 64
    again = RandomItems(seed=3).get(torch.tensor([2047, 5, 1024]))
    assert torch.equal(again.items, batch.items[[2047, 5, 1024]])
    assert not torch.equal(RandomItems(seed=4).get(torch.arange(4)).items, batch.items[:4])


@settings(max_examples=25, deadline=None)
@given(
    container=st.tuples(st.integers(4, 12), st.integers(4, 12), st.integers(4, 12)),
    order=st.sampled_from(["z", "stack"]),
    seed=st.integers(0, 10_000),
)
def test_cut_pieces_tile_the_container(container, order, seed):
    rng = np.random.default_rng(seed)
    pieces = cut_container(container, rng)
    sizes = pieces[:, 3:]
    assert ((sizes >= 2) & (sizes <= 5)).all()
    assert int(sizes.prod(1).sum()) == int(np.prod(container))
    occupied = np.zeros(container, dtype=int)
    for x, y, z, lx, ly, lz in pieces:
        occupied[x : x + lx, y : y + ly, z : z + lz] += 1
    assert (occupied == 1).all()
    emitted = pieces[order_pieces(pieces, order, rng)]
    assert sorted(map(tuple, emitted.tolist())) == sorted(map(tuple, pieces.tolist()))


def _directly_below(upper, lower):
    x, y, z, lx, ly, _ = upper
    x2, y2, z2, lx2, ly2, lz2 = lower
    return z2 + lz2 == z and x < x2 + lx2 and x2 < x + lx and y < y2 + ly2 and y2 < y + ly


@pytest.mark.parametrize("seed", range(20))
def test_cut1_is_sorted_by_bottom_z_and_cut2_respects_stacking(seed):
    cut1 = cut_sequence((10, 10, 10), "z", np.random.default_rng(seed))
    assert (np.diff(cut1[:, 2]) >= 0).all()
    cut2 = cut_sequence((10, 10, 10), "stack", np.random.default_rng(seed))
    for i, piece in enumerate(cut2):
        for later in cut2[i + 1 :]:
            assert not _directly_below(piece, later), "a piece came before one it rests on"
    first_floor = cut1[cut1[:, 2] == 0]
    assert int((first_floor[:, 3] * first_floor[:, 4]).sum()) == 100  # CUT-1 starts by tiling the floor


@pytest.mark.parametrize("order", ["z", "stack"])
def test_replaying_the_cut_positions_fills_the_container(order):
    for seed in range(10):
        pieces = cut_sequence((10, 10, 10), order, np.random.default_rng(seed))
        env = PackingEnv(items=[pieces[:, 3:].tolist()], orientations=1, support="full")
        td = env.reset()
        for x, y, z, lx, ly, lz in pieces.tolist():
            td["action"] = torch.tensor([x * 10 + y])
            td = env.step(td)["next"]
            assert td["placement"][0].tolist() == [x, y, z, lx, ly, lz]
        assert td["utilization"].item() == 1.0
        assert td["done"].item()


def test_cut_source_lengths_match_the_published_statistics():
    lengths = CutItems((10, 10, 10), "z", seed=0).get(torch.arange(1000)).lengths.float()
    assert 24.0 < lengths.mean().item() < 29.0  # published test sets: 26.3 (CUT-1), 27.3 (CUT-2)
    assert lengths.min() >= 8 and lengths.max() <= 125


@pytest.mark.parametrize("suffix", [".pt", ".json", ".npz"])
def test_sequence_files_round_trip(tmp_path, suffix):
    sequences = generate_sequences("cut2", 5, seed=1) + [[[2, 3, 4]], [[10, 10, 10], [5, 5, 5]]]
    path = tmp_path / f"seq{suffix}"
    save_sequences(path, sequences, container=None if suffix == ".pt" else (10, 10, 10))
    assert load_sequences(path) == sequences
    source = make_item_source(path)
    assert source.num_sequences == 7
    batch = source.get(torch.tensor([6, 7]))
    assert batch.items[0, :2].tolist() == [[10, 10, 10], [5, 5, 5]]
    assert batch.items[1, :len(sequences[0])].tolist() == sequences[0]


@pytest.mark.parametrize("sequences, container, kept", [
    ([[[2, 3, 4, 1.5]]], None, "item weights"), ([[[2, 3, 4]]], (10, 10, 10), "a container")])
def test_published_format_refuses_what_it_cannot_hold(tmp_path, sequences, container, kept):
    path = tmp_path / "seq.pt"
    with pytest.raises(SequenceFileError, match=f"holds item sizes only, not {kept}; write .json or .npz"):
        save_sequences(path, sequences, container=container)
    assert not path.exists()


def test_published_format_is_a_plain_torch_list(tmp_path):
    path = tmp_path / "published.pt"
    torch.save([[[2, 2, 2], [3, 4, 5]], [[5, 5, 5]]], path)
    env = PackingEnv(batch_size=2, items=str(path), orientations=2, support="zhao")
    td = env.reset()
    assert td["item"].tolist() == [[2, 2, 2], [5, 5, 5]]
    assert td["sequence_index"].tolist() == [0, 1]


def test_weights_column_is_read(tmp_path):
    path = tmp_path / "weighted.json"
    path.write_text(json.dumps({"sequences": [[[2, 2, 2, 1.5], [3, 3, 3, 0.5]]]}))
    env = PackingEnv(items=str(path), orientations=1, support="full", load_order=True)
    td = env.reset()
    assert td["item_weight"].tolist() == [[1.5]]


@pytest.mark.parametrize(
    "content, message",
    [
        ("[]", "no sequences|non-empty"),
        ('{"other": 1}', "no 'sequences'"),
        ('{"sequences": [[[2, 2, 2]]], "weights": [[1.5]]}', r"unknown JSON entries \['weights'\]; a file holds "
                                                          r"'sequences' \(an item's weight is its fourth column\)"),
        ("[[[2, 2]]]", "must be a non-empty list"),
        ("[[[2, 0, 2]]]", "positive integers"),
        ("[[[2, 2.5, 2]]]", "positive integers"),
        ('[[["a", 2, 2]]]', "not a list of numeric items"),
        ("[[[true, 3, 3]]]", r"sequence 0 item 0 is \[True, 3, 3\]; sides and weights must be numbers, not booleans"),
        ("[[[2, 2, 2, 1.5], [3, 3, 3, true]]]", r"item 1 is \[3, 3, 3, True\]; .* not booleans"),
        ("[[[true, true, true]]]", r"not a list of numeric items \(items of type bool\)"),
        ("[[]]", "must be a non-empty list"),
        ("not json", "cannot read"),
    ],
)
def test_malformed_files_fail_clearly(tmp_path, content, message):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(SequenceFileError, match=message):
        load_sequences(path)


@pytest.mark.parametrize("content", [b"garbage, not numpy", b"PK\x03\x04 truncated zip"])
def test_a_file_named_npz_that_is_no_npz_archive_says_so(tmp_path, content):
    path = tmp_path / "bad.npz"
    path.write_bytes(content)
    with pytest.raises(SequenceFileError, match=r"bad.npz: not an NPZ archive \(a zip of .npy arrays"):
        load_sequences(path)


PADDED = np.full((2, 3, 3), 2)  # sequences of 3 and 2 items
PADDED[1, 2] = 0


@pytest.mark.parametrize(
    "arrays, message",
    [
        ({"weights": np.ones((2, 3, 1))},
         r"NPZ 'weights' must be numbers of shape \(S, max_len\) = \(2, 3\) like 'items', got float64 of shape \(2, 3, 1\)"),
        ({"weights": np.ones((2, 2))}, r"'weights' .* got float64 of shape \(2, 2\)"),
        ({"weights": np.ones((2, 3), bool)}, r"'weights' .* got bool of shape \(2, 3\)"),
        ({"lengths": np.array([1.5, 2.0])}, "NPZ 'lengths' must be integers, got float64"),
        ({"lengths": np.array([True, True])}, "NPZ 'lengths' must be integers, got bool"),
        ({"items": PADDED.astype(bool)}, r"items of type bool"),
        # used to be cut off without a word
        ({"lengths": np.array([3, 1])}, r"NPZ sequence 1 has nonzero items past its length 1 \(the padding must be "
                                        r"zeros: are its 'lengths' right\?\)"),
    ],
)
def test_malformed_npz_arrays_are_named(tmp_path, arrays, message):
    path = tmp_path / "bad.npz"
    np.savez(path, **{"items": PADDED, "lengths": np.array([3, 2]), **arrays})
    with pytest.raises(SequenceFileError, match=message):
        load_sequences(path)


@pytest.mark.parametrize("suffix", [".pt", ".json", ".npz"])
def test_a_directory_is_not_a_sequence_file(tmp_path, suffix):
    path = tmp_path / f"x{suffix}"
    path.mkdir()
    with pytest.raises(SequenceFileError, match=f"x\\{suffix}: sequence path is not a file"):
        load_sequences(path)


def test_missing_and_unknown_files_fail_clearly(tmp_path):
    with pytest.raises(SequenceFileError, match="not found"):
        load_sequences(tmp_path / "missing.pt")
    with pytest.raises(SequenceFileError, match="suffix"):
        load_sequences(tmp_path / "file.csv")
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"not a torch file")
    with pytest.raises(SequenceFileError) as error:  # one line, not torch's pages on weights_only
        load_sequences(broken)
    assert str(error.value) == (f"{broken}: not a torch-saved list of sequences of [l, w, h] items, as the "
                                "published files are (torch.load fails: UnpicklingError)")
    with pytest.raises(ValueError, match="unknown item source"):
        PackingEnv(items="cut3")


def test_test_file_command_is_reproducible(tmp_path):
    main(["--out", str(tmp_path / "a"), "--num", "20", "--seed", "5"])
    main(["--out", str(tmp_path / "b"), "--num", "20", "--seed", "5"])
    for dataset in ("rs", "cut1", "cut2"):
        first = load_sequences(tmp_path / "a" / f"{dataset}.npz")
        assert first == load_sequences(tmp_path / "b" / f"{dataset}.npz")
        assert first == generate_sequences(dataset, 20, seed=5)


def test_committed_test_files_match_the_generator():
    from pathlib import Path

    folder = Path(__file__).resolve().parents[1] / "data" / "test"
    for dataset in ("rs", "cut1", "cut2"):
        sequences = load_sequences(folder / f"{dataset}.npz")
        assert len(sequences) == 2000
        assert sequences[:50] == generate_sequences(dataset, 50, seed=2021)
        if dataset != "rs":
            assert all(sum(l * w * h for l, w, h in s) == 1000 for s in sequences)


def test_a_sequence_file_is_read_once_until_it_changes(tmp_path, monkeypatch):
    import binpack.envs.items as items_module

    reads = []
    read = items_module.read_validated
    monkeypatch.setattr(items_module, "read_validated", lambda path: reads.append(path) or read(path))
    path = tmp_path / "s.json"
    save_sequences(path, [[[2, 2, 2], [3, 3, 3]]], container=(10, 10, 10))
    first, second = make_item_source(str(path)), make_item_source(str(path), seed=1)
    assert len(reads) == 1 and torch.equal(first.items, second.items)
    save_sequences(path, [[[4, 4, 4]], [[5, 5, 5], [2, 2, 2]]], container=(10, 10, 10))
    changed = make_item_source(str(path))
    assert len(reads) == 2 and changed.num_sequences == 2 and changed.items[1, 0].tolist() == [5, 5, 5]


def test_the_test_set_writer_takes_the_generators_options(tmp_path):
    main(["--out", str(tmp_path), "--num", "6", "--datasets", "rs", "--item-option", "sides=[1, 3]",
          "--item-option", "sequence_length=7"])
    sequences = load_sequences(tmp_path / "rs.npz")
    assert sequences == generate_sequences("rs", 6, 2021, sides=[1, 3], sequence_length=7)
    assert {side for sequence in sequences for item in sequence for side in item} <= {1, 3}
    assert {len(sequence) for sequence in sequences} == {7}


@pytest.mark.parametrize("args, message", [
    (["--num", "0"], "--num must be >= 1, got 0"),
    (["--datasets", "rs", "foo"], "unknown datasets ['foo']"),
    (["--container", "0", "10", "10"], "--container must be three positive ints, got [0, 10, 10]"),
    (["--format", "pt", "--container", "20", "20", "20"], "--format pt holds item sizes only"),
    (["--item-option", "sides"], "--item-option takes KEY=VALUE, got 'sides'"),
    (["--item-option", "sides=[1, 2]"], "cut1: unknown item_options ['sides'] for 'cut1'"),  # rs would be written first
    (["--datasets", "rs", "--item-option", "sides=[1, 20]"],
     "rs: item type [1, 1, 20] does not fit the container [10, 10, 10] in any orientation"),
])
def test_the_test_set_writer_refuses_bad_arguments_before_writing(tmp_path, capsys, args, message):
    with pytest.raises(SystemExit) as exit_info:
        main(["--out", str(tmp_path / "out"), "--num", "5", *args])
    assert exit_info.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_the_test_set_writer_refuses_a_file_as_its_folder(tmp_path, capsys):
    file = tmp_path / "rs.npz"
    file.write_text("mine")
    with pytest.raises(SystemExit) as exit_info:
        main(["--out", str(file), "--num", "5"])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and f"--out must name a folder (the files are written into it), got the file {file}" in err
    assert err.startswith("usage: python -m binpack.envs.datasets")
    assert file.read_text() == "mine"
