"""Recurrent PPO: GAE, episode-boundary resets, sequence minibatches, learning, exact resume."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from tbro_domains.navigation.agents import (
    NavPolicy,
    PolicyConfig,
    PPOConfig,
    PPOTrainer,
    RolloutStorage,
    compute_gae,
    evaluate_policy,
    summarize,
)
from tbro_domains.navigation.agents.toy_env import ToyNavEnv

torch.set_num_threads(1)

SMALL = PolicyConfig(hidden=32, visual_dim=32, map_dim=32, goal_dim=8, action_dim=8)


def toy(max_steps: int = 12) -> ToyNavEnv:
    return ToyNavEnv(length=5, max_steps=max_steps)


def make_policy(agent: str = "nomap", seed: int = 0) -> NavPolicy:
    torch.manual_seed(seed)
    return NavPolicy(toy().observation_space, 4, agent, SMALL)


def test_gae_matches_hand_computation_with_done_in_middle() -> None:
    g, lam = 0.9, 0.8
    r = torch.tensor([[1.0], [2.0], [0.5], [-1.0]])
    v = torch.tensor([[0.5], [1.0], [0.2], [0.3]])
    d = torch.tensor([[0.0], [1.0], [0.0], [0.0]])  # episode ends after step 1
    last = torch.tensor([0.7])
    adv, ret = compute_gae(r, v, d, last, g, lam)
    # by hand, backwards
    d3 = -1.0 + g * 0.7 - 0.3
    a3 = d3
    d2 = 0.5 + g * 0.3 - 0.2
    a2 = d2 + g * lam * a3
    d1 = 2.0 - 1.0  # done: no bootstrap, no carry-over
    a1 = d1
    d0 = 1.0 + g * 1.0 - 0.5
    a0 = d0 + g * lam * a1
    expected = torch.tensor([[a0], [a1], [a2], [a3]])
    assert torch.allclose(adv, expected, atol=1e-6)
    assert torch.allclose(ret, expected + v, atol=1e-6)


def test_gae_lambda_one_is_discounted_return_to_episode_end() -> None:
    g = 0.95
    r = torch.tensor([1.0, 0.0, 2.0, 1.0, 3.0])[:, None]
    v = torch.rand(5, 1)
    d = torch.tensor([0.0, 0.0, 1.0, 0.0, 0.0])[:, None]
    last = torch.tensor([4.0])
    _, ret = compute_gae(r, v, d, last, g, 1.0)
    want = [1 + g * 0 + g * g * 2, 0 + g * 2, 2.0, 1 + g * 3 + g * g * 4, 3 + g * 4]
    assert torch.allclose(ret[:, 0], torch.tensor(want), atol=1e-5)


def test_zero_mask_resets_memory_exactly() -> None:
    torch.manual_seed(0)  # the observations and the perturbation are drawn: fix them
    pol = make_policy()
    space = toy().observation_space
    space.seed(0)
    T, B = 6, 2
    obs = {
        k: torch.as_tensor(np.stack([[space[k].sample() for _ in range(B)] for _ in range(T)]))
        for k in pol.obs_keys
    }
    obs = {k: v.float() if k != "prev_action" else v.long() for k, v in obs.items()}
    masks = torch.ones(T, B)
    masks[3, 0] = 0.0  # env 0 starts a new episode at t = 3
    h0 = torch.randn(B, SMALL.hidden)
    with torch.no_grad():
        logits, values, feats, _ = pol.forward_seq(obs, h0, masks)
        fresh, fresh_v, _, _ = pol.forward_seq(
            {k: v[3:, :1] for k, v in obs.items()}, torch.zeros(1, SMALL.hidden), torch.ones(3, 1)
        )
        changed = {k: v.clone() for k, v in obs.items()}
        changed["rgbd"][:3] = torch.rand_like(changed["rgbd"][:3])
        logits2, values2, feats2, _ = pol.forward_seq(changed, h0, masks)
        _, _, feats3, _ = pol.forward_seq(obs, h0 + torch.randn_like(h0), masks)
    assert torch.allclose(logits[3:, :1], fresh, atol=1e-6)
    assert torch.allclose(values[3:, :1], fresh_v, atol=1e-6)
    # after the reset env 0 cannot depend on its previous episode; env 1 (no reset) does
    assert torch.allclose(logits2[3:, 0], logits[3:, 0], atol=1e-6)
    assert torch.allclose(values2[3:, 0], values[3:, 0], atol=1e-6)
    assert torch.allclose(feats2[3:, 0], feats[3:, 0], atol=1e-6)
    # the initial memory: env 0 forgets it at the reset, env 1 still carries it
    assert torch.allclose(feats3[3:, 0], feats[3:, 0], atol=1e-6)
    assert float((feats3[3:, 1] - feats[3:, 1]).abs().max()) > 1e-2


def test_rollout_masks_follow_episode_ends_and_replay_matches() -> None:
    pol = make_policy()
    cfg = PPOConfig(num_envs=4, rollout_len=40, num_minibatches=2)
    tr = PPOTrainer(lambda: toy(max_steps=5), pol, cfg, seed=3, total_updates=1)
    tr._begin_chunk(0)
    episodes = tr.collect()
    st = tr.storage
    assert episodes and st.dones.sum() == len(episodes)
    assert torch.equal(st.masks[0], torch.zeros(4))  # chunk start = episode start
    assert torch.equal(st.masks[1:], 1.0 - st.dones[:-1])
    # SAME_STEP autoreset: the observation after a done is a fresh reset (prev_action = none)
    new_ep = st.masks == 0
    assert bool((st.obs["prev_action"][new_ep] == 4).all())
    assert bool((st.obs["prev_action"][~new_ep] != 4).all())
    # replaying the stored sequences reproduces what the collector computed step by step
    with torch.no_grad():
        logits, values, _, _ = pol.forward_seq(st.obs, st.h0, st.masks)
    logp = torch.log_softmax(logits, -1).gather(-1, st.actions[..., None])[..., 0]
    assert torch.allclose(values, st.values, atol=1e-5)
    assert torch.allclose(logp, st.logprobs, atol=1e-5)
    tr.close()


def test_truncation_is_bootstrapped_and_cuts_gae() -> None:
    pol = make_policy()
    with torch.no_grad():  # always turn right (never FOUND), constant value 2
        pol.actor.weight.zero_()
        pol.actor.bias.copy_(torch.tensor([-50.0, -50.0, -50.0, 50.0]))
        pol.critic.weight.zero_()
        pol.critic.bias.fill_(2.0)
    cfg = PPOConfig(num_envs=2, rollout_len=9, num_minibatches=1, gamma=0.9)
    tr = PPOTrainer(lambda: toy(max_steps=3), pol, cfg, seed=0, total_updates=1)
    tr._begin_chunk(0)
    tr.collect()
    st = tr.storage
    expected_dones = torch.zeros(9, 2)
    expected_dones[[2, 5, 8]] = 1.0
    assert torch.equal(st.dones, expected_dones)
    want = torch.full((9, 2), -0.01) + 0.9 * 2.0 * expected_dones
    assert torch.allclose(st.rewards, want, atol=1e-6)
    tr.close()


def test_episodes_cut_by_the_chunk_reset_are_counted_in_the_log() -> None:
    # Each chunk starts with a reset of every env: the episodes still running are cut. They
    # must show up in the log row of the chunk's last update, not silently disappear.
    N, T, chunk = 3, 8, 2
    cfg = PPOConfig(num_envs=N, rollout_len=T, num_minibatches=1, chunk_updates=chunk)
    tr = PPOTrainer(lambda: toy(max_steps=6), make_policy(seed=1), cfg, seed=4, total_updates=4)
    rows = []
    for _ in range(4):
        rows.append(tr.train_update())
        if tr.at_checkpoint():
            # envs whose last step ended an episode hold a fresh one with no step yet: not cut
            assert rows[-1]["episodes_cut"] == N - int(tr.storage.dones[-1].sum())
    tr.close()
    assert [r["episodes_cut"] > 0 for r in rows] == [False, True, False, True]
    for first in range(0, 4, chunk):
        part = rows[first : first + chunk]
        # every env step of the chunk belongs to a finished or to a cut episode
        steps = sum(r["episodes"] * r.get("ep_steps", 0.0) for r in part)
        steps += part[-1]["episodes_cut"] * part[-1]["cut_steps"]
        assert steps == pytest.approx(N * T * chunk)
        assert sum(r["episodes"] for r in part) > 0  # both kinds occur in this run
        assert {"cut_return", "cut_success", "cut_progress"} <= set(part[-1])


def test_minibatches_are_whole_sequences_partitioning_envs() -> None:
    space = toy().observation_space
    T, N = 5, 6
    st = RolloutStorage(T, N, space, ("rgbd", "goal", "prev_action"), hidden=3)
    for t in range(T):
        obs = {
            "rgbd": torch.zeros(N, *space["rgbd"].shape),
            "goal": torch.zeros(N, 3),
            "prev_action": torch.zeros(N, dtype=torch.long),
        }
        obs["rgbd"][:, 0, 0, 0] = t * 100 + torch.arange(N)  # tag = 100 t + env
        st.insert_obs(t, obs, torch.ones(N))
    st.actions[:] = torch.arange(T)[:, None] * 10 + torch.arange(N)[None]
    st.h0[:] = torch.arange(N, dtype=torch.float32)[:, None]
    seen: list[int] = []
    for mb in st.minibatches(3, torch.Generator().manual_seed(0)):
        idx = mb["env_idx"]
        assert mb["obs"]["rgbd"].shape[:2] == (T, 2)
        tags = mb["obs"]["rgbd"][:, :, 0, 0, 0]
        assert torch.equal(tags, torch.arange(T)[:, None] * 100.0 + idx[None].float())
        assert torch.equal(mb["actions"], torch.arange(T)[:, None] * 10 + idx[None])
        assert torch.equal(mb["h0"][:, 0], idx.float())
        seen += idx.tolist()
    assert sorted(seen) == list(range(N))
    with pytest.raises(ValueError, match="num_minibatches"):
        next(st.minibatches(4))


def uniform_policy() -> NavPolicy:
    pol = make_policy()
    with torch.no_grad():
        pol.actor.weight.zero_()
        pol.actor.bias.zero_()
    return pol


def test_short_ppo_run_beats_random_policy() -> None:
    # The tiny learning test, with the default FOUND bias and unclipped value loss. FOUND is the
    # whole toy task, so the FOUND-averse initial policy needs 60 constant-lr updates here
    # (success 0.97) where a uniform one needed 40 decayed ones (at 40: 0.24 instead of 0.95).
    pol = make_policy("nomap", seed=0)
    cfg = PPOConfig(
        num_envs=8, rollout_len=32, epochs=4, num_minibatches=2, lr=5e-3, linear_decay=False
    )
    tr = PPOTrainer(toy, pol, cfg, seed=0, total_updates=60)
    tr.train()
    tr.close()
    trained = evaluate_policy(pol, toy, episodes=128, num_envs=8, seed=11)
    rand = evaluate_policy(uniform_policy(), toy, episodes=128, num_envs=8, seed=11)
    rt = np.array([e["return"] for e in trained])
    rr = np.array([e["return"] for e in rand])
    # Welch t statistic well above 3 (fixed seeds: deterministic)
    t_stat = (rt.mean() - rr.mean()) / np.sqrt(rt.var() / len(rt) + rr.var() / len(rr))
    assert t_stat > 3.0, (rt.mean(), rr.mean())
    assert rt.mean() > rr.mean() + 1.0
    s_trained = summarize(trained, ["success"])["success_mean"]
    s_rand = summarize(rand, ["success"])["success_mean"]
    assert s_trained > 0.6 > s_rand


def test_resume_from_checkpoint_equals_uninterrupted_run() -> None:
    cfg = PPOConfig(num_envs=4, rollout_len=16, num_minibatches=2, chunk_updates=2)

    def fresh() -> PPOTrainer:
        return PPOTrainer(
            toy, make_policy("oracleegomap_aux", seed=5), cfg, seed=7, total_updates=4
        )

    a = fresh()
    a.train()
    b = fresh()
    saved: list[bytes] = []

    def save(tr: PPOTrainer) -> None:
        buf = io.BytesIO()
        torch.save(tr.state_dict(), buf)
        saved.append(buf.getvalue())

    b.train_update()
    b.train_update()
    save(b)
    c = fresh()  # a new process: fresh objects, state only from the checkpoint
    c.load_state_dict(torch.load(io.BytesIO(saved[0]), weights_only=False))
    assert c.update_idx == 2
    c.train()
    for (na, pa), (_, pc) in zip(
        a.policy.state_dict().items(), c.policy.state_dict().items(), strict=True
    ):
        assert torch.equal(pa, pc), na
    assert [r["ep_return"] for r in a.rows if "ep_return" in r] == [
        r["ep_return"] for r in c.rows if "ep_return" in r
    ]
    assert len(c.rows) == 4
    # and different seeds really give different runs
    d = PPOTrainer(toy, make_policy("oracleegomap_aux", seed=5), cfg, seed=8, total_updates=4)
    d.train()
    assert not torch.equal(d.policy.actor.weight, a.policy.actor.weight)
    for tr in (a, b, c, d):
        tr.close()


def test_checkpoint_with_other_config_is_rejected() -> None:
    cfg = PPOConfig(num_envs=2, rollout_len=4, num_minibatches=1, chunk_updates=1)
    a = PPOTrainer(toy, make_policy(), cfg, seed=0, total_updates=1)
    a.train()
    other = PPOTrainer(toy, make_policy(), cfg, seed=1, total_updates=1)
    with pytest.raises(ValueError, match="seed"):
        other.load_state_dict(a.state_dict())
    a.close()
    other.close()


def test_critic_loss_does_not_depend_on_the_policy_clip() -> None:
    # The policy clip decays with the lr (to 1e-3 at the end); it used to clip the value loss
    # too, which froze the critic on returns of 10-45. Shift the critic (and the actor) so V
    # (and the ratio) move away from the stored values, then compare two policy clips.
    def batch_and_trainer(value_clip: float | None) -> tuple[PPOTrainer, dict]:
        cfg = PPOConfig(num_envs=2, rollout_len=12, num_minibatches=1, value_clip=value_clip)
        tr = PPOTrainer(toy, make_policy(seed=2), cfg, seed=0, total_updates=1)
        tr._begin_chunk(0)
        tr.collect()
        with torch.no_grad():
            tr.policy.critic.bias += 1.0
            tr.policy.actor.bias[1] += 0.5
        return tr, next(tr.storage.minibatches(1))

    tr, mb = batch_and_trainer(None)
    wide, narrow = tr.losses(mb, 0.2, 0.0, 1.0), tr.losses(mb, 1e-3, 0.0, 1.0)
    assert float(wide["value_loss"]) == float(narrow["value_loss"])
    assert float(wide["policy_loss"]) != float(narrow["policy_loss"])  # the clip does act
    with torch.no_grad():
        _, values, _, _ = tr.policy.forward_seq(mb["obs"], mb["h0"], mb["masks"])
    mse = 0.5 * ((values - mb["returns"]) ** 2).mean()
    assert float(wide["value_loss"]) == pytest.approx(float(mse), rel=1e-6)
    tr.close()
    # the optional value clip is its own fixed width, still independent of the policy clip
    tr, mb = batch_and_trainer(0.5)
    mb = {**mb, "returns": values + 0.1}  # V moved 1.0 towards the returns: the clip bites
    a, b = tr.losses(mb, 0.2, 0.0, 1.0), tr.losses(mb, 1e-3, 0.0, 1.0)
    assert float(a["value_loss"]) == float(b["value_loss"])
    v_clip = mb["values"] + (values - mb["values"]).clamp(-0.5, 0.5)
    want = 0.5 * torch.max((values - mb["returns"]) ** 2, (v_clip - mb["returns"]) ** 2).mean()
    assert float(a["value_loss"]) == pytest.approx(float(want), rel=1e-6)
    assert float(a["value_loss"]) > 0.5 * 0.1**2 + 1e-3  # above the unclipped loss
    tr.close()


def test_aux_heads_get_gradients_only_in_aux_agent() -> None:
    cfg = PPOConfig(num_envs=2, rollout_len=8, num_minibatches=1)
    for agent in ("nomap", "oraclemap", "oracleegomap", "oracleegomap_aux"):
        pol = make_policy(agent)
        tr = PPOTrainer(toy, pol, cfg, seed=0, total_updates=1)
        tr._begin_chunk(0)
        tr.collect()
        mb = next(tr.storage.minibatches(1))
        assert bool(mb["aux_valid"].all())  # the toy env labels every step
        out = tr.losses(mb, 0.2, 0.0, 1.0)
        aux_params = [n for n, _ in pol.named_parameters() if n.startswith("aux_")]
        if agent != "oracleegomap_aux":
            assert aux_params == [] and not any(k.startswith("aux_") for k in out)
            tr.close()
            continue
        assert set(aux_params) >= {"aux_seen.weight", "aux_direction.weight", "aux_distance.weight"}
        # the auxiliary losses alone reach the aux heads and the GRU, but not the actor
        pol.zero_grad()
        (out["aux_seen"] + out["aux_direction"] + out["aux_distance"]).backward()
        for name in ("aux_seen.weight", "aux_direction.weight", "aux_distance.weight"):
            assert pol.get_parameter(name).grad.abs().sum() > 0, name
        assert pol.gru.weight_ih_l0.grad.abs().sum() > 0
        assert pol.actor.weight.grad is None or pol.actor.weight.grad.abs().sum() == 0
        # the PPO losses alone do not touch the aux heads
        pol.zero_grad()
        out = tr.losses(mb, 0.2, 0.0, 1.0)
        (out["policy_loss"] + out["value_loss"] - out["entropy"]).backward()
        g = pol.aux_seen.weight.grad
        assert g is None or g.abs().sum() == 0
        tr.close()


def test_separate_aux_clip_adds_the_two_gradients_each_clipped() -> None:
    max_norm = 0.05  # small enough that both parts are clipped
    cfg = PPOConfig(num_envs=2, rollout_len=8, num_minibatches=1, max_grad_norm=max_norm,
                    aux_clip="separate")
    pol = make_policy("oracleegomap_aux")
    tr = PPOTrainer(toy, pol, cfg, seed=0, total_updates=1)
    tr._begin_chunk(0)
    tr.collect()
    mb = next(tr.storage.minibatches(1))
    params = [p for p in pol.parameters() if p.requires_grad]

    def clipped(loss: torch.Tensor) -> list[torch.Tensor]:
        gs = torch.autograd.grad(loss, params, allow_unused=True, retain_graph=True)
        gs = [torch.zeros_like(p) if g is None else g for p, g in zip(params, gs, strict=True)]
        norm = torch.sqrt(sum((g**2).sum() for g in gs))
        assert float(norm) > max_norm  # the clip is active on this part
        return [g * (max_norm / (norm + 1e-6)) for g in gs]

    out = tr.losses(mb, 0.2, 0.0, 1.0)
    assert torch.allclose(out["loss"], out["ppo_loss"] + out["aux_loss"])
    expected = [a + b for a, b in zip(clipped(out["ppo_loss"]), clipped(out["aux_loss"]),
                                      strict=True)]
    out = tr.losses(mb, 0.2, 0.0, 1.0)
    pol.zero_grad(set_to_none=True)
    gn, gn_aux = tr._separately_clipped(out["ppo_loss"], out["aux_loss"])
    assert float(gn) > max_norm and float(gn_aux) > max_norm
    for p, e in zip(params, expected, strict=True):
        got = torch.zeros_like(p) if p.grad is None else p.grad
        assert torch.allclose(got, e, atol=1e-7)
    # the actor gets only the (clipped) PPO part: its norm is at most the clip
    assert float(pol.actor.weight.grad.norm()) <= max_norm + 1e-6
    tr.close()


def test_aux_clip_changes_nothing_for_agents_without_aux_heads() -> None:
    finals = []
    for mode in ("joint", "separate"):
        pol = make_policy("oracleegomap")
        cfg = PPOConfig(num_envs=2, rollout_len=8, num_minibatches=1, aux_clip=mode)
        tr = PPOTrainer(toy, pol, cfg, seed=0, total_updates=2)
        rows = [tr.train_update() for _ in range(2)]
        assert "grad_norm_aux" not in rows[-1]
        finals.append(torch.cat([p.detach().flatten() for p in pol.parameters()]))
        tr.close()
    assert torch.equal(finals[0], finals[1])


def test_bad_config_errors_name_the_key() -> None:
    with pytest.raises(ValueError, match="aux_clip"):
        PPOConfig(aux_clip="both")
    with pytest.raises(ValueError, match="num_minibatches"):
        PPOConfig(num_envs=8, num_minibatches=3)
    with pytest.raises(ValueError, match="rollout_len"):
        PPOConfig(rollout_len=0)
    with pytest.raises(ValueError, match="gae_lambda"):
        PPOConfig(gae_lambda=1.5)
    with pytest.raises(ValueError, match="lr"):
        PPOConfig(lr=float("nan"))
    with pytest.raises(ValueError, match="value_clip"):
        PPOConfig(value_clip=0.0)
    with pytest.raises(ValueError, match="hidden"):
        PolicyConfig(hidden=0)
    with pytest.raises(TypeError, match="bogus"):
        PPOConfig(bogus=1)  # type: ignore[call-arg]
    with pytest.raises(ValueError, match="total_updates"):
        PPOTrainer(toy, make_policy(), PPOConfig(), seed=0, total_updates=0)


def test_constant_lr_run_extended_from_its_checkpoint_equals_the_longer_run() -> None:
    # benchmarks/nav_baselines.py raises the budget of a finished run by training on from its
    # last checkpoint; with a constant lr that must be the run that had the larger budget.
    cfg = PPOConfig(num_envs=4, rollout_len=8, num_minibatches=2, chunk_updates=2,
                    linear_decay=False)
    long = PPOTrainer(toy, make_policy("oracleegomap", seed=3), cfg, seed=4, total_updates=4)
    long.train()
    short = PPOTrainer(toy, make_policy("oracleegomap", seed=3), cfg, seed=4, total_updates=2)
    short.train()
    buf = io.BytesIO()
    torch.save(short.state_dict(), buf)
    more = PPOTrainer(toy, make_policy("oracleegomap", seed=3), cfg, seed=4, total_updates=4)
    more.load_state_dict(torch.load(io.BytesIO(buf.getvalue()), weights_only=False))
    more.train()
    for (name, a), (_, b) in zip(
        long.policy.state_dict().items(), more.policy.state_dict().items(), strict=True
    ):
        assert torch.equal(a, b), name
    for tr in (long, short, more):
        tr.close()


def test_update_threads_apply_to_the_update_only() -> None:
    cfg = PPOConfig(num_envs=2, rollout_len=4, num_minibatches=1, update_threads=2)
    tr = PPOTrainer(toy, make_policy(), cfg, seed=0, total_updates=1)
    seen: list[int] = []
    inner = tr._epochs

    def spy(*args: object) -> None:
        seen.append(torch.get_num_threads())
        inner(*args)  # type: ignore[arg-type]

    tr._epochs = spy  # type: ignore[method-assign]
    before = torch.get_num_threads()
    tr.train()
    tr.close()
    assert seen == [2]
    assert torch.get_num_threads() == before
    with pytest.raises(ValueError, match="update_threads"):
        PPOConfig(update_threads=0)


def test_device_plumbing_without_a_gpu() -> None:
    # No GPU here: the device path is checked as far as the CPU allows. Minibatches (nested
    # dicts) move to the policy's device, the GRU state is created there, and a "cuda" request
    # without a GPU is a clear error naming the argument.
    from tbro_domains.navigation.agents.ppo import _to_device
    from tbro_domains.navigation.train import resolve_device

    mb = {"obs": {"rgbd": torch.zeros(2, 3)}, "actions": torch.zeros(2, dtype=torch.long)}
    moved = _to_device(mb, torch.device("meta"))
    assert moved["obs"]["rgbd"].device.type == "meta" and moved["actions"].device.type == "meta"
    assert _to_device(mb, torch.device("cpu")) is mb
    pol = make_policy().to("meta")
    assert pol.device.type == "meta" and pol.initial_state(3).device.type == "meta"
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="device"):
        resolve_device("gpu0")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA GPU"):
            resolve_device("cuda")
