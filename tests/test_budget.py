"""The step budget that the test suite shrinks (``$PURPOSER_LITE_BUDGET``, ``training.budget``)."""
import pytest

from purposer_lite.experiments import BUDGETS
from purposer_lite.pose_prior import PosePriorConfig
from purposer_lite.targets import TargetConfig
from purposer_lite.train_gpt import GPTTrainConfig
from purposer_lite.train_vq import VQTrainConfig
from purposer_lite.training import BUDGET_ENV, budget, budget_scale


def test_unset_means_the_full_budget(monkeypatch):
    monkeypatch.delenv(BUDGET_ENV, raising=False)
    assert budget_scale() == 1.0 and budget(1800) == 1800
    assert (VQTrainConfig().steps, GPTTrainConfig().steps, TargetConfig().steps, PosePriorConfig().steps) == (2000, 1800, 3000, 1500)
    assert BUDGETS["notebook"].scaled() == BUDGETS["notebook"]


def test_a_share_scales_every_default_and_nothing_given(monkeypatch):
    monkeypatch.setenv(BUDGET_ENV, "0.25")
    assert (VQTrainConfig().steps, GPTTrainConfig().steps, TargetConfig().steps, PosePriorConfig().steps) == (500, 450, 750, 375)
    assert GPTTrainConfig(steps=7).steps == 7                      # an explicit count is kept
    assert budget(1) == 1 and budget(3) == 1                       # never zero steps
    b = BUDGETS["tiny"].scaled()
    assert (b.gpt_steps, b.vq_steps, b.prior_steps, b.post_steps, b.max_clips) == (8, 10, 12, 1, 24)
    # a different budget is a different cache key: the configs differ
    monkeypatch.setenv(BUDGET_ENV, "1")
    assert GPTTrainConfig() != GPTTrainConfig(steps=450)


def test_each_planner_configuration_has_its_budget(monkeypatch):
    monkeypatch.delenv(BUDGET_ENV, raising=False)
    assert GPTTrainConfig.locomotion().steps == 1000
    assert GPTTrainConfig.interaction() == GPTTrainConfig(corrupt=0.7, lr=3e-3)      # its own corruption and rate
    assert GPTTrainConfig.named("interaction", corrupt=0.5).corrupt == 0.5          # an explicit value is kept
    assert GPTTrainConfig.named("locomotion", seed=3) == GPTTrainConfig(steps=1000, seed=3)
    assert GPTTrainConfig.locomotion(steps=7).steps == 7                # an explicit count is kept
    monkeypatch.setenv(BUDGET_ENV, "0.25")
    assert (GPTTrainConfig.locomotion().steps, GPTTrainConfig.named("interaction").steps) == (250, 450)
    with pytest.raises(ValueError, match="no budget for configuration 'walking'.*'locomotion' and 'interaction'"):
        GPTTrainConfig.named("walking")


@pytest.mark.parametrize("text", ["abc", "0", "-0.5", "1.5", "nan", "inf"])
def test_a_bad_budget_names_the_variable(monkeypatch, text):
    monkeypatch.setenv(BUDGET_ENV, text)
    with pytest.raises(ValueError, match=rf"PURPOSER_LITE_BUDGET={text!r}.*\(0, 1\]"):
        GPTTrainConfig()


@pytest.mark.parametrize("args", [("purposer_lite", "demo", "--out", "{tmp}/demo"),
                                  ("purposer_lite.experiments", "table1", "--out", "{tmp}/t1", "--budget", "tiny")])
def test_the_commands_name_a_bad_budget_before_any_work(tmp_path, args):
    import os
    import subprocess
    import sys

    env = dict(os.environ, PURPOSER_LITE_BUDGET="abc", PURPOSER_LITE_CACHE=str(tmp_path / "cache"))
    r = subprocess.run([sys.executable, "-m", *(a.format(tmp=tmp_path) for a in args)], env=env, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 1 and "PURPOSER_LITE_BUDGET='abc'" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "cache").exists()          # nothing built or trained first
