"""Attention against a literal transcription of its equations, one window and one key at a time."""

import math

import pytest
import torch

from predictor.attention import AttentionPool, LuongAttention

B, T, D = 3, 5, 4


def reference_context(att, query, keys, mask):
    """c = sum_i a_i h_i, a = softmax over the real steps of s_i (the docstring's three scores)."""
    contexts, all_weights = [], []
    for b in range(query.shape[0]):
        q = query[b]
        scores = []
        for i in range(keys.shape[1]):
            h = keys[b, i]
            if att.score_kind == "dot":
                s = q @ h
            elif att.score_kind == "general":
                s = q @ att.weight @ h
            else:
                s = torch.exp(att.log_scale) * (q @ h) / ((q.norm() + 1e-6) * (h.norm() + 1e-6))
            scores.append(s)
        scores = torch.stack(scores)
        real = mask[b] if mask is not None else torch.ones(keys.shape[1], dtype=torch.bool)
        weights = torch.zeros_like(scores)
        weights[real] = torch.softmax(scores[real], dim=0)
        contexts.append((weights[:, None] * keys[b]).sum(0))
        all_weights.append(weights)
    return torch.stack(contexts), torch.stack(all_weights)


def _inputs(seed):
    gen = torch.Generator().manual_seed(seed)
    query = torch.randn(B, D, generator=gen, dtype=torch.float64, requires_grad=True)
    keys = torch.randn(B, T, D, generator=gen, dtype=torch.float64, requires_grad=True)
    mask = torch.ones(B, T, dtype=torch.bool)
    mask[0, :2] = False  # padding first, as the windows have it
    mask[2, :4] = False
    return query, keys, mask


@pytest.mark.parametrize("score", ["dot", "general", "cosine"])
@pytest.mark.parametrize("masked", [True, False])
def test_luong_attention_and_its_gradients_match_the_equations(score, masked):
    torch.manual_seed(0)
    att = LuongAttention(D, score).double()
    query, keys, mask = _inputs(1)
    mask = mask if masked else None
    context, weights = att(query, keys, mask)
    ref_context, ref_weights = reference_context(att, query, keys, mask)
    torch.testing.assert_close(context, ref_context, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(weights, ref_weights, rtol=1e-12, atol=1e-12)
    if masked:
        assert (weights[~mask] == 0).all()  # exactly 0, not just small
    probe = torch.randn(B, D, dtype=torch.float64)
    params = [query, keys] + list(att.parameters())
    grads = torch.autograd.grad((context * probe).sum(), params)
    ref_grads = torch.autograd.grad((ref_context * probe).sum(), params)
    for got, want in zip(grads, ref_grads):
        torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("score", ["dot", "general", "cosine"])
def test_prepared_keys_serve_every_query_like_a_fresh_call(score):
    torch.manual_seed(0)
    att = LuongAttention(D, score).double()
    _, keys, mask = _inputs(2)
    prepared = att.prepare(keys, mask)
    for seed in range(3):
        query = torch.randn(B, D, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
        for got, want in zip(att.attend(query, keys, prepared), att(query, keys, mask)):
            torch.testing.assert_close(got, want, rtol=0, atol=0)


def test_attention_pool_matches_the_weighted_sum():
    pool = AttentionPool(D).double()
    with torch.no_grad():
        pool.query.copy_(torch.tensor([0.5, -1.0, 0.25, 2.0]))
    _, states, mask = _inputs(3)
    states = states.detach()
    pooled = pool(states, mask)
    for b in range(B):
        real = states[b][mask[b]]
        weights = torch.tensor([math.exp(float(h @ pool.query.detach())) for h in real], dtype=torch.float64)
        want = (weights[:, None] * real).sum(0) / weights.sum()
        torch.testing.assert_close(pooled[b], want, rtol=1e-12, atol=1e-12)
