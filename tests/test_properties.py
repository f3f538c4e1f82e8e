"""Property-based tests (hypothesis) of the public entry points: for arbitrary shapes, dtypes,
NaN / inf, empty and huge sizes, each call either works (and its result has the promised shape and
range) or raises a ValueError whose message names the argument at fault. Any other exception
type, or a result of the wrong shape, fails the test.

``pytest tests/test_properties.py --hypothesis-show-statistics`` prints the examples run per test."""
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from data_synth.scene import SceneConfig, generate_scene
from purposer_lite.autoencoder import MotionVQ, VQConfig
from purposer_lite.conditioning import Conditions
from purposer_lite.gpt import GPTConfig, PurposerGPT
from purposer_lite.long_term import CommandError, check_names, parse_commands
from purposer_lite.sampling import sample

# derandomized: the same examples on every run and machine (a CI run fails or passes for the code, not the draw)
SETTINGS = settings(max_examples=80, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow])
G, K, STEPS = 3, 11, 8
torch.manual_seed(0)
GPT = PurposerGPT(GPTConfig.locomotion(n_layer=1, n_head=2, n_embd=32, point_width=16, groups=G, codes=K, steps=STEPS)).eval()
VQ = MotionVQ(VQConfig(width=16, blocks=1, groups=G, codes=K, code_dim=4)).eval()

DTYPES = st.sampled_from([torch.float32, torch.float64, torch.int64, torch.bool, torch.float16])
VALUES = st.one_of(st.just(0.0), st.floats(-3, 3), st.sampled_from([float("nan"), float("inf"), -float("inf"), 1e9]))


@st.composite
def tensors(draw, shape, dims=None):
    """A tensor of the usual ``shape``, or (sometimes) of another one; any dtype; a few odd values."""
    if draw(st.integers(0, 7)) == 0:              # one field in eight of another shape
        shape = tuple(draw(st.integers(0, 4)) for _ in range(draw(st.integers(0, 4) if dims is None else st.just(dims))))
    dtype = draw(st.just(torch.float32) | DTYPES)
    x = torch.rand(shape, generator=torch.Generator().manual_seed(draw(st.integers(0, 99)))) * 2 - 1
    if x.numel() and draw(st.integers(0, 7)) == 0:  # and one in eight with an odd value
        x.view(-1)[draw(st.integers(0, x.numel() - 1))] = draw(VALUES)
    if dtype in (torch.int64, torch.bool):
        x = torch.nan_to_num(x, 0, 0, 0)
    return x.to(dtype)


@st.composite
def labels(draw, shape, n):
    """Integer labels in [0, n) of ``shape``, sometimes out of range or of another dtype or shape."""
    if draw(st.integers(0, 5)) == 0:
        return draw(tensors(shape))
    x = torch.randint(0, n, shape, generator=torch.Generator().manual_seed(draw(st.integers(0, 99))))
    if x.numel() and draw(st.integers(0, 7)) == 0:
        x.view(-1)[0] = draw(st.sampled_from([-1, n, 10**6]))
    return x


def _names_argument(e: Exception, names) -> bool:
    return any(n in str(e) for n in names)


COND_NAMES = ("points", "point_labels", "action", "path", "goal", "target", "Conditions", "batch", "clip")


def maybe(data, strategy):
    """The strategy's value, or (one time in ten) None: a missing field."""
    return None if data.draw(st.integers(0, 9)) == 0 else data.draw(strategy)


@settings(SETTINGS, max_examples=150)
@given(B=st.integers(0, 3) | st.integers(1, 3), N=st.integers(0, 6) | st.integers(1, 6), data=st.data())
def test_sample_works_or_names_the_bad_condition(B, N, data):
    cond = Conditions(
        points=maybe(data, tensors((B, N, 3))),
        point_labels=maybe(data, labels((B, N), 8)),
        action=maybe(data, labels((B,), 5)),
        path=maybe(data, tensors((B, STEPS, 2))),
        goal=maybe(data, tensors((B, 2))))
    k = data.draw(st.integers(1, 2))
    try:
        out = sample(GPT, cond, k=k, seed=0)
    except ValueError as e:
        assert _names_argument(e, COND_NAMES), f"unhelpful message: {e}"
        event("a clear error")
        return
    event("worked")
    assert out.shape == (B * k, STEPS, G) and out.dtype == torch.long and 0 <= out.min() and out.max() < K


@SETTINGS
@given(steps=st.one_of(st.none(), st.integers(-3, 12)), temperature=st.one_of(st.floats(-1, 3), VALUES),
       top_k=st.one_of(st.none(), st.integers(-1, 20)), seed=st.one_of(st.none(), st.integers(-5, 2**40)))
def test_sample_settings_work_or_name_the_argument(steps, temperature, top_k, seed):
    B = 2
    g = torch.Generator().manual_seed(0)
    cond = Conditions(points=torch.rand(B, 5, 3, generator=g), point_labels=torch.zeros(B, 5, dtype=torch.long),
                      action=torch.zeros(B, dtype=torch.long), path=torch.zeros(B, STEPS, 2), goal=torch.zeros(B, 2))
    if steps is not None and 1 <= steps < STEPS:
        cond.path = cond.path[:, :steps]
    try:
        out = sample(GPT, cond, steps=steps, temperature=temperature, top_k=top_k, seed=seed)
    except ValueError as e:
        assert _names_argument(e, ("steps", "temperature", "top_k", "seed")), f"unhelpful message: {e}"
        event("a clear error")
        return
    event("worked")
    assert out.shape == (B, steps or STEPS, G) and 0 <= out.min() and out.max() < K


@SETTINGS
@given(T=st.integers(0, 9), data=st.data())
def test_autoencoder_encode_works_or_names_the_motion(T, data):
    root, rot = data.draw(tensors((1, T, 3))), data.draw(tensors((1, T, 22, 6)))
    try:
        idx = VQ.encode(root, rot)
    except ValueError as e:
        assert _names_argument(e, ("motion", "root", "rot6d", "frames", "clips")), f"unhelpful message: {e}"
        event("a clear error")
        return
    event("worked")
    assert idx.shape == (1, T // 2, G) and 0 <= idx.min() and idx.max() < K


@SETTINGS
@given(data=st.data())
def test_autoencoder_decode_works_or_names_the_indices(data):
    x = data.draw(tensors((1, 4, G), dims=3))
    if data.draw(st.booleans()):
        x = (x * data.draw(st.sampled_from([1, 5, 11, 100]))).long()
    try:
        root, rot = VQ.decode(x)
    except ValueError as e:
        assert "indices" in str(e), f"unhelpful message: {e}"
        event("a clear error")
        return
    event("worked")
    assert root.shape == (x.shape[0], 2 * x.shape[1], 3) and rot.shape == (x.shape[0], 2 * x.shape[1], 22, 6)
    assert torch.isfinite(root).all() and torch.isfinite(rot).all()


COMMANDS = st.lists(st.tuples(st.sampled_from(["sit", "lie", "walk", "Sit ", "jump"]),
                              st.sampled_from(["chair", "bed", "couch", " table", "chair#1", "sofa"])), max_size=24)
TOKENS = st.sampled_from(["sit", "lie", "walk", "jump", ":", ",", "chair", "bed", "#2", " ", "sofa"])


@SETTINGS
@given(text=st.one_of(COMMANDS.map(lambda c: ",".join(f"{a}:{o}" for a, o in c)), st.text(max_size=60),
                      st.lists(TOKENS, max_size=12).map("".join), st.integers(), st.none()))
def test_commands_parse_or_give_a_command_error(text):
    try:
        cmds = check_names(parse_commands(text))
    except CommandError as e:
        assert str(e), "an empty message"
        event("a clear error")
        return
    event("worked")
    assert cmds and all(isinstance(a, str) and isinstance(o, str) for a, o in cmds)


@SETTINGS
@given(scene_id=st.one_of(st.integers(0, 50), st.integers(-3, 10**12), st.floats(), st.text(max_size=3), st.booleans()),
       seed=st.one_of(st.integers(0, 1000), st.integers(-3, 2**70), st.floats(), st.text(max_size=3)),
       require=st.lists(st.sampled_from(["chair", "bed", "couch", "sofa", "table"]), max_size=2))
def test_generate_scene_works_or_names_the_argument(scene_id, seed, require):
    try:
        scene = generate_scene(scene_id, seed, SceneConfig(require=tuple(require)))
    except ValueError as e:
        assert _names_argument(e, ("scene_id", "seed", "require")), f"unhelpful message: {e}"
        event("a clear error")
        return
    event("worked")
    assert scene.id == scene_id and all(any(o.label == r for o in scene.objects) for r in require)
    assert np.all(np.asarray(scene.size) > 0)


@pytest.mark.parametrize("bad", [{"n_head": 0}, {"n_layer": 0}, {"n_embd": 33, "n_head": 2}, {"codes": 1},
                                 {"dropout": 1.0}, {"steps": -1}, {"scene": "token"}])
def test_gpt_configs_that_cannot_work_are_refused(bad):
    with pytest.raises(ValueError, match=next(iter(bad)) if "n_embd" not in bad else "divisible"):
        GPTConfig(**bad)


@pytest.mark.parametrize("bad", [{"width": 0}, {"groups": 0}, {"codes": 1}, {"code_dim": 0}, {"downsample": 0},
                                 {"blocks": -1}, {"beta": float("nan")}])
def test_autoencoder_configs_that_cannot_work_are_refused(bad):
    with pytest.raises(ValueError, match=f"VQConfig.{next(iter(bad))}"):
        VQConfig(**bad)
