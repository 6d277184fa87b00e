import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from hypothesis import given, settings
from hypothesis import strategies as st

from neurofeat.training.losses import (
    ES2FeatLoss,
    LossConfig,
    PairTargets,
    correspondence_from_homography,
    correspondence_from_matches,
    descriptor_loss,
    detector_loss,
    detector_loss_from_labels,
    keypoint_map_to_cell_labels,
    pair_loss,
    semantic_loss,
    total_loss,
)


def _loop_labels(kp: np.ndarray, valid: np.ndarray | None, c: int):
    """Reference: explicit loops over cells and pixels, highest score, first in raster order."""
    b, h, w = kp.shape
    labels = np.full((b, h // c, w // c), c * c, dtype=np.int64)
    cell_valid = np.ones_like(labels, dtype=bool)
    for bi in range(b):
        for i in range(h // c):
            for j in range(w // c):
                best, best_score = None, -np.inf
                for dy in range(c):
                    for dx in range(c):
                        v = kp[bi, i * c + dy, j * c + dx]
                        if v > 0 and v > best_score:
                            best, best_score = dy * c + dx, v
                if best is not None:
                    labels[bi, i, j] = best
                if valid is not None:
                    cell_valid[bi, i, j] = valid[bi, i * c : (i + 1) * c, j * c : (j + 1) * c].all()
    return labels, cell_valid


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    density=st.floats(0.0, 0.2),
    cell=st.sampled_from([2, 4, 8]),
    use_valid=st.booleans(),
    integer_scores=st.booleans(),
)
def test_cell_labels_match_loop_reference(seed, density, cell, use_valid, integer_scores):
    rng = np.random.default_rng(seed)
    b, h, w = 2, 2 * cell, 3 * cell
    scores = rng.integers(1, 4, (b, h, w)) if integer_scores else rng.random((b, h, w))
    kp = np.where(rng.random((b, h, w)) < density, scores, 0).astype(np.float32)
    valid = rng.random((b, h, w)) > 0.05 if use_valid else None
    labels, cell_valid = keypoint_map_to_cell_labels(
        torch.from_numpy(kp),
        cell,
        "score",
        valid_mask=None if valid is None else torch.from_numpy(valid),
    )
    ref_labels, ref_valid = _loop_labels(kp, valid, cell)
    np.testing.assert_array_equal(labels.numpy(), ref_labels)
    np.testing.assert_array_equal(cell_valid.numpy(), ref_valid)


def test_cell_label_index_follows_pixel_shuffle_order():
    kp = torch.zeros(1, 16, 16)
    kp[0, 8 + 3, 5] = 1.0  # cell (1, 0), pixel (dy, dx) = (3, 5)
    labels, _ = keypoint_map_to_cell_labels(kp)
    assert labels[0, 1, 0] == 3 * 8 + 5
    assert labels[0, 0, 0] == labels[0, 0, 1] == labels[0, 1, 1] == 64
    # A one-hot logit map at that label, pixel-shuffled, lights exactly that pixel.
    onehot = F.one_hot(labels, 65).permute(0, 3, 1, 2).float()
    back = F.pixel_shuffle(onehot[:, :64], 8)[0, 0]
    assert torch.equal(back, kp[0])


def test_random_tie_break_picks_only_keypoints_and_all_of_them():
    kp = torch.zeros(1, 8, 8, dtype=torch.bool)
    positions = {(1, 2), (4, 4), (7, 0)}
    for y, x in positions:
        kp[0, y, x] = True
    seen = set()
    gen = torch.Generator().manual_seed(0)
    for _ in range(60):
        labels, _ = keypoint_map_to_cell_labels(kp, tie_break="random", generator=gen)
        k = int(labels[0, 0, 0])
        seen.add((k // 8, k % 8))
    assert seen == positions


def test_detector_loss_hand_computed():
    logits = torch.zeros(1, 65, 1, 2)
    logits[0, 10, 0, 0] = 2.0  # cell 0 labelled 10
    kp = torch.zeros(1, 8, 16)
    kp[0, 1, 2] = 1.0  # label 1*8+2 = 10 in cell 0; cell 1 is a dustbin
    expected_cell0 = -2.0 + math.log(math.exp(2.0) + 64)
    expected_cell1 = math.log(65.0)
    got = detector_loss(logits, kp)
    assert got.item() == pytest.approx((expected_cell0 + expected_cell1) / 2, rel=1e-6)
    valid = torch.ones(1, 8, 16, dtype=torch.bool)
    valid[0, 0, 15] = False  # one invalid pixel removes cell 1
    got_valid = detector_loss(logits, kp, valid_mask=valid)
    assert got_valid.item() == pytest.approx(expected_cell0, rel=1e-6)


def test_detector_loss_gradient_is_softmax_minus_onehot():
    logits = torch.randn(1, 65, 1, 1, dtype=torch.float64, requires_grad=True)
    labels = torch.tensor([[[7]]])
    detector_loss_from_labels(logits, labels).backward()
    expected = torch.softmax(logits.detach()[0, :, 0, 0], 0)
    expected[7] -= 1
    torch.testing.assert_close(logits.grad[0, :, 0, 0], expected)


def test_descriptor_loss_hand_computed_and_scale_invariant():
    # Cells (raster order): A0=[1,0], A1=[0,1]; B0=[1,0], B1=[0.6,0.8]; s = identity.
    desc_a = torch.tensor([[1.0, 0.0], [0.0, 1.0]]).T.reshape(1, 2, 1, 2)
    desc_b = torch.tensor([[1.0, 0.0], [0.6, 0.8]]).T.reshape(1, 2, 1, 2)
    corr = torch.eye(2, dtype=torch.bool)[None]
    # pos: 0.5*max(0, 1-1) + 0.5*max(0, 1-0.8) = 0.1; neg: max(0, 0.6-0.2) + max(0, 0-0.2) = 0.4
    rows = descriptor_loss(desc_a, desc_b, corr)
    pairs = descriptor_loss(desc_a, desc_b, corr, normalization="pairs")
    assert rows.item() == pytest.approx(0.5 / 2)
    assert pairs.item() == pytest.approx(0.5 / 4)
    scaled = descriptor_loss(3.0 * desc_a, 0.5 * desc_b, corr)
    assert scaled.item() == pytest.approx(rows.item())
    # pair_valid drops the (A0, B1) negative: total 0.1 over 2 rows
    valid = torch.ones(1, 2, 2, dtype=torch.bool)
    valid[0, 0, 1] = False
    assert descriptor_loss(desc_a, desc_b, corr, valid).item() == pytest.approx(0.1 / 2)


def test_descriptor_loss_gradcheck():
    desc_a = torch.randn(1, 4, 2, 2, dtype=torch.float64, requires_grad=True)
    desc_b = torch.randn(1, 4, 2, 2, dtype=torch.float64, requires_grad=True)
    corr = torch.eye(4, dtype=torch.bool)[None]
    assert torch.autograd.gradcheck(
        lambda a, b: descriptor_loss(a, b, corr, lambda_d=0.5), (desc_a, desc_b)
    )


def test_semantic_loss_matches_paper_bce():
    logits = torch.randn(2, 1, 4, 4)
    y = (torch.rand(2, 4, 4) > 0.5).float()
    p = torch.sigmoid(logits[:, 0])
    expected = -(y * torch.log(p) + (1 - y) * torch.log(1 - p)).mean()
    torch.testing.assert_close(semantic_loss(logits, y), expected)
    valid = torch.zeros(2, 4, 4, dtype=torch.bool)
    valid[0, 0, 0] = True
    one = -(y[0, 0, 0] * torch.log(p[0, 0, 0]) + (1 - y[0, 0, 0]) * torch.log(1 - p[0, 0, 0]))
    torch.testing.assert_close(semantic_loss(logits, y, valid), one)


def test_total_loss_weights_descriptor_by_ten():
    parts = total_loss(torch.tensor(1.0), torch.tensor(0.25), torch.tensor(0.5))
    assert parts.total.item() == pytest.approx(1.0 + 10 * 0.25 + 0.5)
    assert parts.as_floats() == {
        "total": 4.0, "det": 1.0, "desc": 0.25, "sem": 0.5, "spikes": 0.0, "distill": 0.0,
        "event_free": 0.0,
    }  # fmt: skip
    assert total_loss(torch.tensor(2.0)).total.item() == 2.0


def test_correspondence_from_identity_and_shift_homography():
    corr, valid = correspondence_from_homography(torch.eye(3), (16, 24))
    assert torch.equal(corr[0], torch.eye(6, dtype=torch.bool))
    assert valid.all()
    shift = torch.tensor([[1.0, 0, 8.0], [0, 1, 0], [0, 0, 1]])
    corr, valid = correspondence_from_homography(shift[None], (16, 24))
    # cell (r, c) of A lands on (r, c+1) of B; the last column leaves the image
    for i in range(6):
        r, c = divmod(i, 3)
        if c < 2:
            assert corr[0, i].nonzero().flatten().tolist() == [r * 3 + c + 1]
            assert valid[0, i].all()
        else:
            assert not corr[0, i].any() and not valid[0, i].any()


def test_correspondence_from_matches_marks_matched_cells():
    xy_a = np.array([[3.0, 2.0], [17.0, 9.0]])  # cells 0 and (1, 2) -> 5
    xy_b = np.array([[9.0, 1.0], [1.0, 12.0]])  # cells 1 and (1, 0) -> 3
    corr, valid = correspondence_from_matches([(xy_a, xy_b)], (16, 24))
    assert corr.shape == (1, 6, 6)
    assert sorted(map(tuple, corr[0].nonzero().tolist())) == [(0, 1), (5, 3)]
    assert sorted(map(tuple, valid[0].nonzero().tolist())) == [(0, 1), (0, 3), (5, 1), (5, 3)]
    with pytest.raises(ValueError, match="outside"):
        correspondence_from_matches([(np.array([[30.0, 1.0]]), np.array([[1.0, 1.0]]))], (16, 24))


def test_shape_errors_name_the_parameter():
    with pytest.raises(ValueError, match="keypoint_map.*multiples"):
        keypoint_map_to_cell_labels(torch.zeros(1, 10, 16))
    with pytest.raises(ValueError, match="logits shape"):
        detector_loss(torch.zeros(1, 64, 1, 2), torch.zeros(1, 8, 16))
    with pytest.raises(ValueError, match="correspondence must have shape"):
        descriptor_loss(torch.zeros(1, 4, 2, 2), torch.zeros(1, 4, 2, 2), torch.zeros(1, 3, 3))
    with pytest.raises(ValueError, match="target values"):
        semantic_loss(torch.zeros(1, 1, 2, 2), torch.full((1, 2, 2), 2.0))
    with pytest.raises(TypeError, match="labels must be an integer"):
        detector_loss_from_labels(torch.zeros(1, 65, 1, 1), torch.zeros(1, 1, 1))
    with pytest.raises(ValueError, match="negative_margin"):
        LossConfig(negative_margin=1.5)
    with pytest.raises(KeyError, match="desc_raw"):
        pair_loss(
            {"logits": torch.zeros(1, 65, 1, 1)},
            PairTargets(torch.zeros(1, 8, 8), torch.zeros(1, 8, 8), torch.eye(1).bool()[None]),
            {"logits": torch.zeros(1, 65, 1, 1)},
        )


class _TinyNet(torch.nn.Module):
    """A real, small network with the model's output contract (logits, desc_raw, semantic)."""

    def __init__(self) -> None:
        super().__init__()
        self.stem = torch.nn.Conv2d(1, 16, 8, stride=8)
        self.det = torch.nn.Conv2d(16, 65, 1)
        self.desc = torch.nn.Conv2d(16, 32, 1)
        self.sem = torch.nn.Conv2d(1, 1, 3, padding=1)

    def forward(self, x):
        f = torch.relu(self.stem(x))
        return {"logits": self.det(f), "desc_raw": self.desc(f), "semantic_logits": self.sem(x)}


@pytest.fixture
def one_thread():
    """Tiny tensors gain nothing from threads; on a loaded 2-core machine the thread hand-offs
    of thousands of small ops cost far more than the ops themselves."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_training_with_pair_loss_reduces_every_term(one_thread):
    torch.manual_seed(0)
    img_a = torch.rand(2, 1, 16, 32)
    shift = torch.tensor([[1.0, 0, 8.0], [0, 1, 0], [0, 0, 1]])
    img_b = torch.roll(img_a, shifts=8, dims=3)
    kp = torch.zeros(2, 16, 32)
    kp[:, 3, 4] = kp[:, 10, 13] = 1.0
    corr, valid = correspondence_from_homography(shift.expand(2, 3, 3), (16, 32))
    sky = (img_a[:, 0] > 0.5).float()
    targets = PairTargets(
        keypoint_map_a=kp,
        keypoint_map_b=torch.roll(kp, 8, dims=2),
        correspondence=corr,
        pair_valid=valid,
        semantic_a=sky,
        semantic_b=torch.roll(sky, 8, dims=2),
    )
    net = _TinyNet()
    loss_fn = ES2FeatLoss()
    assert "lambda_desc=10.0" in repr(loss_fn)
    opt = torch.optim.Adam(net.parameters(), lr=2e-2)
    first = None
    for _ in range(40):
        parts = loss_fn(net(img_a), targets, net(img_b))
        first = first or parts.as_floats()
        opt.zero_grad()
        parts.total.backward()
        opt.step()
    last = parts.as_floats()
    assert last["total"] == pytest.approx(last["det"] + 10 * last["desc"] + last["sem"], rel=1e-5)
    for key in ("det", "desc", "sem"):
        assert last[key] < 0.9 * first[key], (key, first, last)


def test_pair_loss_trains_the_real_es2feat_heads(one_thread):
    from neurofeat.models import build_model

    model = build_model("ann").train()
    x_a = torch.rand(1, 10, 40, 40)
    x_b = torch.roll(x_a, 8, dims=3)
    kp = torch.zeros(1, 40, 40)
    kp[0, 12, 9] = kp[0, 30, 20] = 1.0
    shift = torch.tensor([[1.0, 0, 8.0], [0, 1, 0], [0, 0, 1]])
    corr, valid = correspondence_from_homography(shift, (40, 40))
    targets = PairTargets(
        kp, torch.roll(kp, 8, dims=2), corr, valid, semantic_a=torch.zeros(1, 40, 40)
    )
    parts = pair_loss(model(x_a), targets, model(x_b))  # FeatureOutputs, semantic [B, H, W]
    terms = parts.as_floats()
    assert terms.pop("spikes") == 0.0  # an ANN fires no spikes
    assert terms.pop("distill") == 0.0  # no teacher
    assert terms.pop("event_free") == 0.0  # not weighed in
    assert all(np.isfinite(v) and v > 0 for v in terms.values())
    parts.total.backward()
    grads = {n: p.grad for n, p in model.named_parameters() if p.requires_grad}
    assert sum(g is not None and bool(g.abs().sum() > 0) for g in grads.values()) > 0.9 * len(grads)


def test_superevent_similarity_clamps_then_normalises_rows_then_columns():
    # Two cells per view with known cosines; the hinge then reads SuperEvent's similarities.
    da = torch.tensor([[[1.0, 0.0], [0.0, 1.0]]])  # [B=1, C=2, N=2]: cells e1, e2
    db = torch.tensor([[[0.6, -1.0], [0.8, 0.0]]])  # cells (0.6, 0.8), (-1, 0)
    desc_a, desc_b = da.view(1, 2, 1, 2), db.view(1, 2, 1, 2)
    corr = torch.tensor([[[True, False], [False, True]]])
    cos = torch.tensor([[0.6, -1.0], [0.8, 0.0]])
    c = cos.clamp(min=0)
    c = c / c.norm(dim=1, keepdim=True).clamp(min=1e-6)  # rows: over the B cells
    c = c / c.norm(dim=0, keepdim=True).clamp(min=1e-6)  # then columns: over the A cells
    s = torch.eye(2)
    per_pair = 0.5 * s * (1.0 - c).clamp(min=0) + (1 - s) * (c - 0.2).clamp(min=0)
    expected = per_pair.sum() / 2
    got = descriptor_loss(desc_a, desc_b, corr, similarity="superevent")
    torch.testing.assert_close(got, expected)
    assert not torch.allclose(got, descriptor_loss(desc_a, desc_b, corr))  # not the cosine one
    with pytest.raises(ValueError, match="similarity must be one of cosine, superevent"):
        descriptor_loss(desc_a, desc_b, corr, similarity="dot")
