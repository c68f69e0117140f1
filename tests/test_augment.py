import torch
from helpers import SyntheticDataset
from test_train import final_weights, tiny_cfg

from harness.train import train
from harness.train.augment import random_shift, shift_offsets


def _images(n=2, v=2, h=6, w=5, c=3):
    return torch.arange(n * v * h * w * c, dtype=torch.int32).reshape(n, v, h, w, c).to(torch.uint8)


def test_centre_offset_is_the_identity_and_a_corner_offset_moves_the_image_by_the_shift():
    img, s = _images(), 2
    centre = torch.full((2, 2, 2), s)
    assert torch.equal(random_shift(img, centre, s), img)
    moved = random_shift(img, torch.zeros((2, 2, 2), dtype=torch.long), s)  # content moves down-right by s
    assert moved.dtype == img.dtype and moved.shape == img.shape
    assert torch.equal(moved[:, :, s:, s:], img[:, :, :-s, :-s])
    assert torch.equal(moved[:, :, 0, 0], img[:, :, 0, 0])  # the border repeats the edge pixel
    assert torch.equal(random_shift(img, centre, 0), img)


def test_offsets_are_drawn_per_stream_position_so_a_resumed_run_sees_the_same_shifts():
    a = shift_offsets(3, [10, 11, 12], views=2, shift=4)
    assert torch.equal(a[1:], shift_offsets(3, [11, 12], views=2, shift=4))
    assert a.min() >= 0 and a.max() <= 8
    assert not torch.equal(a, shift_offsets(4, [10, 11, 12], views=2, shift=4))  # the training seed decides


def test_training_with_the_shift_is_reproducible_and_differs_from_training_without(tmp_path):
    runs = {}
    for name, shift in (("a", 4), ("b", 4), ("off", 0)):
        cfg = tiny_cfg("train.steps=4", f"train.augment_shift={shift}")
        train(cfg, tmp_path / name, SyntheticDataset(cfg), progress=False)
        runs[name] = final_weights(tmp_path / name)
    assert all(torch.equal(runs["a"][k], runs["b"][k]) for k in runs["a"])
    assert any(not torch.equal(runs["a"][k], runs["off"][k]) for k in runs["a"])
