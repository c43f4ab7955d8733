#!/usr/bin/env python3
"""The IBRL update of `s2s-learner rl bench-update`, written in PyTorch as a
user would write it, timed the same way (not a test; PyTorch is not a test
dependency: `learner/bench/run.sh` installs it into `.native/torch-bench`).

Same shapes and steps as `learner/src/rl/ibrl.rs::Ibrl::update_batch`:
  * discriminator reward  r̂ = Σ_k γ^k·λ·log D(f_k)  of the n sampled steps;
  * TD target from the target actor (+ clipped noise) and the frozen π_IL,
    whichever a random subset of 2 target heads values more (min over the
    subset), n-step bootstrap;
  * critic: Σ_e mean_b (Q_e − y)²; actor: −mean min_e Q_e(s, π(s)) with
    dropout on; Polyak targets τ = 0.01; discriminator BCE demos vs policy;
  * Adam (β 0.9/0.999, ε 1e-8, lr 1e-4) on each of the three networks.
Networks: policy 7→256→256→4 (LayerNorm, ReLU, dropout 0.5, tanh), critic E
heads of 11→256→256→1 (LayerNorm, ReLU), discriminator 9→256→256→1.

`--critic loop` is the ensemble as a ModuleList of E MLPs (what most code
does); `--critic batched` stacks the E heads' weights and uses `baddbmm`, as
the Rust learner does. The batch is random data of the right shapes, drawn
once (the content does not change the cost).
"""
import argparse
import json
import math
import random
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

OBS, ACT, DISC = 7, 4, 9


def mlp(inp, hidden, out, dropout):
    layers, d = [], inp
    for h in hidden:
        layers += [nn.Linear(d, h), nn.LayerNorm(h), nn.ReLU()]
        if dropout > 0:
            layers.append(nn.Dropout(dropout))
        d = h
    layers.append(nn.Linear(d, out))
    return nn.Sequential(*layers)


class Policy(nn.Module):
    def __init__(self):
        super().__init__()
        self.net = mlp(OBS, [256, 256], ACT, 0.5)

    def forward(self, obs):
        return torch.tanh(self.net(obs))


class LoopCritic(nn.Module):
    """E independent MLPs, run one after another."""

    def __init__(self, heads):
        super().__init__()
        self.heads = nn.ModuleList(mlp(OBS + ACT, [256, 256], 1, 0.0) for _ in range(heads))

    def forward(self, obs, act, idx=None):
        x = torch.cat([obs, act], 1)
        heads = self.heads if idx is None else [self.heads[i] for i in idx]
        return torch.stack([h(x).view(-1) for h in heads], 0)


class BatchedCritic(nn.Module):
    """The E heads' layers stacked: one baddbmm per layer."""

    def __init__(self, heads, hidden=(256, 256)):
        super().__init__()
        self.w, self.b, self.g, self.beta = (nn.ParameterList() for _ in range(4))
        d = OBS + ACT
        for i, h in enumerate(list(hidden) + [1]):
            bound = 1.0 / math.sqrt(d)
            self.w.append(nn.Parameter(torch.empty(heads, d, h).uniform_(-math.sqrt(6.0 / d), math.sqrt(6.0 / d))))
            self.b.append(nn.Parameter(torch.empty(heads, 1, h).uniform_(-bound, bound)))
            if i < len(hidden):
                self.g.append(nn.Parameter(torch.ones(heads, 1, h)))
                self.beta.append(nn.Parameter(torch.zeros(heads, 1, h)))
            d = h

    def forward(self, obs, act, idx=None):
        x = torch.cat([obs, act], 1)
        pick = (lambda t: t) if idx is None else (lambda t: t.index_select(0, idx))
        e = pick(self.w[0]).shape[0]
        h = x.unsqueeze(0).expand(e, -1, -1)
        for i in range(len(self.w)):
            h = torch.baddbmm(pick(self.b[i]), h, pick(self.w[i]))
            if i < len(self.g):
                h = F.relu(F.layer_norm(h, h.shape[-1:]) * pick(self.g[i]) + pick(self.beta[i]))
        return h.squeeze(-1)


def disc_net():
    return nn.Sequential(nn.Linear(DISC, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, 1))


def soft_update(dst, src, tau):
    with torch.no_grad():
        for d, s in zip(dst.parameters(), src.parameters()):
            d.mul_(1.0 - tau).add_(s, alpha=tau)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--critic-heads", type=int, default=2)
    ap.add_argument("--critic", choices=["loop", "batched"], default="loop")
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--updates", type=int, default=50)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--freeze-critic-in-actor-step", action="store_true",
                    help="turn off the critic's requires_grad for the actor's loss (no critic weight "
                         "gradients there, as the Rust learner; TD3's reference code, like the default, "
                         "computes and discards them)")
    ap.add_argument("--json")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    rng = random.Random(0)
    gamma, sigma, clip, tau, lr, lam, n, subset = 0.99, 0.1, 0.3, 0.01, 1e-4, 0.1, 3, 2
    E, B = a.critic_heads, a.batch

    actor, bc, disc = Policy(), Policy(), disc_net()
    Critic = LoopCritic if a.critic == "loop" else BatchedCritic
    critic = Critic(E)
    actor_t, critic_t = Policy(), Critic(E)
    actor_t.load_state_dict(actor.state_dict())
    critic_t.load_state_dict(critic.state_dict())
    for p in list(bc.parameters()) + list(actor_t.parameters()) + list(critic_t.parameters()):
        p.requires_grad_(False)
    bc.eval()
    actor_t.eval()
    opt_a = torch.optim.Adam(actor.parameters(), lr=lr)
    opt_c = torch.optim.Adam(critic.parameters(), lr=lr)
    opt_d = torch.optim.Adam(disc.parameters(), lr=lr)

    batch = dict(
        obs=torch.rand(B, OBS) * 2 - 1,
        act=torch.rand(B, ACT) * 2 - 1,
        env_ret=torch.zeros(B),
        disc_f=torch.randn(B * n, DISC),
        disc_w=torch.tensor([gamma**k for k in range(n)]).repeat(B, 1),
        boot_obs=torch.rand(B, OBS) * 2 - 1,
        boot_discount=torch.full((B,), gamma**n),
        pos=torch.randn(B, DISC),
        neg=torch.randn(B, DISC),
    )

    def update(b):
        with torch.no_grad():
            disc_ret = (F.logsigmoid(disc(b["disc_f"]).view(-1)).view(B, n) * b["disc_w"]).sum(1) * lam
        ret = b["env_ret"] + disc_ret
        heads = list(range(E))
        rng.shuffle(heads)
        heads = heads[: min(subset, E)]
        idx = heads if a.critic == "loop" else torch.tensor(heads)
        with torch.no_grad():
            a_t = actor_t(b["boot_obs"])
            noise = torch.randn(B, ACT) * sigma
            a_rl = (a_t + noise.clamp(-clip, clip)).clamp(-1.0, 1.0)
            a_il = bc(b["boot_obs"])
            q_rl = critic_t(b["boot_obs"], a_rl, idx).min(0).values
            q_il = critic_t(b["boot_obs"], a_il, idx).min(0).values
            il = q_il > q_rl
            y = ret + b["boot_discount"] * torch.where(il, q_il, q_rl)
            il_frac = il.float().mean().item()
        opt_c.zero_grad()
        q = critic(b["obs"], b["act"])
        critic_loss = (q - y.unsqueeze(0)).square().mean(1).sum()
        critic_loss.backward()
        opt_c.step()
        opt_a.zero_grad()
        actor.train()
        if a.freeze_critic_in_actor_step:
            critic.requires_grad_(False)
        qa = critic(b["obs"], actor(b["obs"])).min(0).values
        actor_loss = -qa.mean()
        actor_loss.backward()
        if a.freeze_critic_in_actor_step:
            critic.requires_grad_(True)
        opt_a.step()
        opt_c.zero_grad()
        soft_update(critic_t, critic, tau)
        soft_update(actor_t, actor, tau)
        opt_d.zero_grad()
        lp, ln = disc(b["pos"]).view(-1), disc(b["neg"]).view(-1)
        logits = torch.cat([lp, ln])
        labels = torch.cat([torch.ones_like(lp), torch.zeros_like(ln)])
        disc_loss = F.binary_cross_entropy_with_logits(logits, labels)
        disc_loss.backward()
        opt_d.step()
        return critic_loss.item(), actor_loss.item(), disc_loss.item(), disc_ret.mean().item(), il_frac

    def act(obs):
        with torch.no_grad():
            actor.eval()
            a_rl = (actor(obs) + torch.randn(1, ACT) * sigma).clamp(-1, 1)
            a_il = bc(obs)
            q = critic_t(obs.repeat(2, 1), torch.cat([a_rl, a_il])).min(0).values
            return (a_il if q[1] > q[0] else a_rl).view(-1).tolist()

    t_act, t_upd = [], []
    obs1 = torch.rand(1, OBS)
    for i in range(a.updates + 5):
        t0 = time.perf_counter()
        act(obs1)
        t1 = time.perf_counter()
        update(batch)
        t2 = time.perf_counter()
        if i >= 5:
            t_act.append((t1 - t0) * 1e3)
            t_upd.append((t2 - t1) * 1e3)

    def timing(v):
        s = sorted(v)
        q = lambda p: s[round((len(s) - 1) * p)]
        return dict(n=len(s), mean_ms=sum(s) / len(s), p50_ms=q(0.5), p99_ms=q(0.99))

    rep = dict(
        implementation=f"PyTorch {torch.__version__}",
        critic=a.critic,
        critic_heads=E,
        batch=B,
        threads=torch.get_num_threads(),
        act=timing(t_act),
        sample=dict(n=0, mean_ms=0.0, p50_ms=0.0, p99_ms=0.0),
        update=timing(t_upd),
    )
    u = rep["update"]
    print(
        f"PyTorch {a.critic}: E = {E}, batch {B}, {rep['threads']} threads: act {rep['act']['mean_ms']:.2f} ms; "
        f"update {u['mean_ms']:.1f} ms (p50 {u['p50_ms']:.1f}, p99 {u['p99_ms']:.1f})"
    )
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rep, f, indent=1)


if __name__ == "__main__":
    main()
