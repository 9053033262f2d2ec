"""RAD: pixel SAC with data augmentation ("translate").

Algorithm: RAD (Laskin et al., "Reinforcement Learning with Augmented Data", NeurIPS 2020) on SAC: every update sees
randomly translated frames. As in RAD's code and the official ResAct settings (`run_cheetah.sh`: render 108,
`--data_augs translate`, `--pre_transform_image_size 100`), frames are rendered at 108 px; an update takes the central
100 px of each stack and places it at a random offset in a zero 108 px canvas, the same offset for o_t and o_{t+1} of
a sample; acting and evaluation place the central 100 px at the canvas' centre.
This is the "RAD" baseline of Liu, Peng and Tian, "Visual Reinforcement Learning with Residual Action" (ResAct,
Table 1). Networks, initialisation and update order follow RAD's `curl_sac.py` (github.com/MishaLaskin/rad); the
defaults are per task, as the sources published them (`--help` with `--env` shows them; resact_bench.training.presets).
Parent file: sac_pixel.py; this file adds the augmentation and its sizes, nothing else.

    python agents/rad.py --env dmc/finger_spin
"""

import functools
import os
from dataclasses import dataclass
from typing import Annotated, Literal, Optional

from resact_bench.perf.threads import set_openmp_env

set_openmp_env()  # before torch loads OpenMP: idle threads then sleep, so runs sharing cores do not collapse
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import torch.optim as optim

from resact_bench.augment import center_crop, center_translate, random_crop, random_translate
from resact_bench.training import presets
from resact_bench.training.run import Bounds, RunArgs, TrainingRun


@dataclass
class Args(RunArgs):
    # the run's flags (task, seed, budget, warm-up, batch and buffer sizes, evaluation, device, records): RunArgs
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment (the agent's name in the run directory)"""
    image_size: Optional[int] = 108
    """side of the rendered frames in pixels (RAD's translate renders 108); None: the task table's (84 for DMC)"""

    # Algorithm specific arguments
    gamma: Annotated[float, Bounds(ge=0, le=1, what="a discount")] = 0.99
    """the discount factor gamma"""
    critic_tau: Annotated[float, Bounds(gt=0, le=1, what="a smoothing coefficient")] = 0.01
    """target smoothing coefficient of the Q-networks"""
    encoder_tau: Annotated[float, Bounds(gt=0, le=1, what="a smoothing coefficient")] = 0.05
    """target smoothing coefficient of the critic's encoder"""
    actor_lr: Annotated[float, Bounds(gt=0, what="a learning rate")] = 1e-3
    """the learning rate of the actor optimizer (per task, --preset sources: 2e-4 on cheetah)"""
    critic_lr: Annotated[float, Bounds(gt=0, what="a learning rate")] = 1e-3
    """the learning rate of the critic optimizer (Q-networks and encoder; per task: 2e-4 on cheetah)"""
    alpha_lr: Annotated[float, Bounds(gt=0, what="a learning rate")] = 1e-4
    """the learning rate of the temperature optimizer"""
    alpha_beta: Annotated[float, Bounds(ge=0, lt=1, what="an Adam beta")] = 0.5
    """Adam's beta1 of the temperature optimizer"""
    init_temperature: Annotated[float, Bounds(gt=0, what="a temperature")] = 0.1
    """initial entropy temperature alpha (learned towards the target entropy -|A|)"""
    policy_frequency: Annotated[int, Bounds(ge=1)] = 2
    """update the actor and the temperature every this many agent steps (delayed)"""
    target_network_frequency: Annotated[int, Bounds(ge=1)] = 2
    """soft-update the target critic every this many agent steps"""
    feature_dim: Annotated[int, Bounds(ge=1)] = 50
    """size of the encoder's output (the latent z_t; per task, --preset sources: 64 on cheetah)"""
    hidden_dim: Annotated[int, Bounds(ge=1)] = 1024
    """width of the actor's and the critics' hidden layers"""
    augmentation: Literal["translate", "crop"] = "translate"
    """RAD's data_augs: translate (official ResAct's) or crop (a random --crop-size window; docs/protocol.md)"""
    crop_size: Annotated[int, Bounds(ge=1)] = 100
    """side of the window: translate's central one, translated (pre_transform_image_size); crop's random one"""
    translate_size: Annotated[int, Bounds(ge=1)] = 108
    """RAD's translate: side of the zero canvas the window is placed in, at a random offset (the networks' input)"""


def weight_init(m):
    """RAD's init: orthogonal Linear weights, delta-orthogonal Conv2d weights (arxiv.org/abs/1806.05393), zero bias."""
    if isinstance(m, nn.Linear):
        nn.init.orthogonal_(m.weight.data)
        m.bias.data.fill_(0.0)
    elif isinstance(m, nn.Conv2d):
        m.weight.data.fill_(0.0)
        m.bias.data.fill_(0.0)
        mid = m.weight.size(2) // 2
        nn.init.orthogonal_(m.weight.data[:, :, mid, mid], nn.init.calculate_gain("relu"))


def scaled(frames, channels_last=False):
    """Frames as stored (uint8) in [0, 1], in channels_last if the networks are (converted once); float ones pass."""
    if frames.dtype != torch.uint8:
        return frames
    return (frames.contiguous(memory_format=torch.channels_last) if channels_last else frames) / 255.0


def make_convs(in_channels, num_layers=4, num_filters=32):
    """RAD/CURL conv stack: 4 conv 3x3 with 32 channels, the first with stride 2, the others stride 1."""
    convs = [nn.Conv2d(in_channels, num_filters, 3, stride=2)]
    convs += [nn.Conv2d(num_filters, num_filters, 3, stride=1) for _ in range(num_layers - 1)]
    return nn.ModuleList(convs)


class Encoder(nn.Module):
    """RAD/CURL pixel encoder: conv stack (ReLU), flatten, FC, LayerNorm; no tanh (RAD's `output_logits=True`)."""

    def __init__(self, obs_shape, feature_dim):
        super().__init__()
        self.convs = make_convs(obs_shape[0])
        with torch.no_grad():
            n_flatten = self.forward_conv(torch.zeros(1, *obs_shape)).shape[1]
        self.fc = nn.Linear(n_flatten, feature_dim)
        self.ln = nn.LayerNorm(feature_dim)

    def forward_conv(self, obs):
        h = scaled(obs)
        for conv in self.convs:
            h = torch.relu(conv(h))
        return h.flatten(1)

    def forward(self, obs, detach=False, conv=None):
        """z_t; `conv`: `forward_conv`'s output, if computed already."""
        h = self.forward_conv(obs) if conv is None else conv
        if detach:  # RAD: the actor loss trains the actor's FC + LayerNorm, never the shared conv layers
            h = h.detach()
        return self.ln(self.fc(h))

    def tie_convs(self, source):
        """Share `source`'s conv layers (RAD's `copy_conv_weights_from`: the actor uses the critic's convs)."""
        self.convs = source.convs


def mlp(in_dim, width, out_dim):
    """RAD's heads: Linear -> ReLU -> Linear -> ReLU -> Linear."""
    return nn.Sequential(
        nn.Linear(in_dim, width), nn.ReLU(), nn.Linear(width, width), nn.ReLU(), nn.Linear(width, out_dim)
    )


class QNetwork(nn.Module):
    def __init__(self, feature_dim, action_dim, hidden_dim):
        super().__init__()
        self.trunk = mlp(feature_dim + action_dim, hidden_dim, 1)

    def forward(self, z, action):
        return self.trunk(torch.cat([z, action], dim=1))


class Critic(nn.Module):
    """Twin Q-networks on the encoder's latent: Q(z_t, a_t)."""

    def __init__(self, obs_shape, action_dim, feature_dim, hidden_dim):
        super().__init__()
        self.encoder = Encoder(obs_shape, feature_dim)
        self.qf1 = QNetwork(feature_dim, action_dim, hidden_dim)
        self.qf2 = QNetwork(feature_dim, action_dim, hidden_dim)
        self.apply(weight_init)

    def forward(self, obs, action, detach_encoder=False, conv=None):
        z = self.encoder(obs, detach=detach_encoder, conv=conv)
        return self.qf1(z, action), self.qf2(z, action)


LOG_STD_MAX = 2
LOG_STD_MIN = -10


class Actor(nn.Module):
    """Squashed Gaussian policy: a = tanh(u), u ~ N(mean, std), mean and log-std from an MLP on the latent."""

    def __init__(self, obs_shape, action_dim, feature_dim, hidden_dim):
        super().__init__()
        self.encoder = Encoder(obs_shape, feature_dim)
        self.trunk = mlp(feature_dim, hidden_dim, 2 * action_dim)
        self.apply(weight_init)

    def forward(self, obs, detach_encoder=False, conv=None):
        """Mean and log-std of the pre-tanh Gaussian."""
        z = self.encoder(obs, detach=detach_encoder, conv=conv)
        mean, log_std = self.trunk(z).chunk(2, dim=-1)
        log_std = torch.tanh(log_std)
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (log_std + 1)  # From SpinUp / Denis Yarats
        return mean, log_std

    def get_action(self, obs, detach_encoder=False, conv=None):
        """A reparameterised sample, its log-probability (change of variables through tanh), the mean action."""
        mean, log_std = self(obs, detach_encoder, conv)
        std = log_std.exp()
        normal = torch.distributions.Normal(mean, std, validate_args=False)  # no sync: the run checks losses
        x_t = normal.rsample()  # for reparameterization trick (mean + std * N(0,1))
        y_t = torch.tanh(x_t)
        log_prob = normal.log_prob(x_t)
        # Enforcing Action Bound
        log_prob -= torch.log(1 - y_t.pow(2) + 1e-6)
        log_prob = log_prob.sum(1, keepdim=True)
        return y_t, log_prob, torch.tanh(mean)


def soft_update(net, target_net, tau):
    with torch.no_grad():
        for param, target_param in zip(net.parameters(), target_net.parameters()):
            target_param.lerp_(param, tau)


def make_learner(args, input_shape, action_dim, device):
    """The networks and optimizers by name: what `update` takes, what a checkpoint saves (with the run's state)."""
    adam = functools.partial(optim.Adam, fused=True if torch.device(device).type == "cuda" else None)  # fused on CUDA
    critic = Critic(input_shape, action_dim, args.feature_dim, args.hidden_dim).to(device)
    critic_target = Critic(input_shape, action_dim, args.feature_dim, args.hidden_dim).to(device)
    critic_target.load_state_dict(critic.state_dict())
    actor = Actor(input_shape, action_dim, args.feature_dim, args.hidden_dim).to(device)
    actor.encoder.tie_convs(critic.encoder)
    critic_optimizer = adam(critic.parameters(), lr=args.critic_lr)
    # the tied conv layers belong to the critic: the actor loss never reaches them (detach_encoder=True)
    actor_optimizer = adam([p for name, p in actor.named_parameters() if "convs" not in name], lr=args.actor_lr)
    log_alpha = torch.tensor(np.log(args.init_temperature), dtype=torch.float32, device=device, requires_grad=True)
    a_optimizer = adam([log_alpha], lr=args.alpha_lr, betas=(args.alpha_beta, 0.999))
    learner = dict(critic=critic, critic_target=critic_target, actor=actor, log_alpha=log_alpha)
    learner.update(critic_optimizer=critic_optimizer, actor_optimizer=actor_optimizer, a_optimizer=a_optimizer)
    return learner


def update(
    batch, agent_steps, args, *, critic, critic_target, actor, log_alpha, critic_optimizer, actor_optimizer, a_optimizer
):
    """One gradient step of the critic; of the actor and temperature, and the targets, at their frequencies."""
    target_entropy = -float(batch.action.shape[1])  # -|A|
    # ALGO LOGIC: RAD's translate (or crop), the same random offset for o_t and o_{t+1} of a sample
    if args.augmentation == "crop":
        obs, next_obs = random_crop(batch.obs, batch.next_obs, out_size=args.crop_size)
    else:
        obs, next_obs = center_crop(batch.obs, batch.next_obs, out_size=args.crop_size)
        obs, next_obs = random_translate(obs, next_obs, out_size=args.translate_size)
    obs, next_obs = scaled(obs, args.channels_last), scaled(next_obs, args.channels_last)  # once each
    alpha = log_alpha.exp().detach()
    with torch.no_grad():
        next_action, next_log_prob, _ = actor.get_action(next_obs)
        qf1_next_target, qf2_next_target = critic_target(next_obs, next_action)
        min_qf_next_target = torch.min(qf1_next_target, qf2_next_target) - alpha * next_log_prob
        next_q_value = batch.reward + batch.not_done * args.gamma * min_qf_next_target
    qf1_a_values, qf2_a_values = critic(obs, batch.action)
    qf_loss = F.mse_loss(qf1_a_values, next_q_value) + F.mse_loss(qf2_a_values, next_q_value)
    critic_optimizer.zero_grad()
    qf_loss.backward()
    critic_optimizer.step()
    losses = {"losses/qf_loss": qf_loss.detach(), "losses/qf1_values": qf1_a_values.mean().detach()}

    if agent_steps % args.policy_frequency == 0:  # TD 3 Delayed update support
        with torch.no_grad():  # o_t's conv features, once for both heads: each detaches them
            conv = critic.encoder.forward_conv(obs)
        pi, log_pi, _ = actor.get_action(obs, detach_encoder=True, conv=conv)
        qf1_pi, qf2_pi = critic(obs, pi, detach_encoder=True, conv=conv)
        actor_loss = (alpha * log_pi - torch.min(qf1_pi, qf2_pi)).mean()
        actor_optimizer.zero_grad()
        actor_loss.backward()
        actor_optimizer.step()

        alpha_loss = (log_alpha.exp() * (-log_pi - target_entropy).detach()).mean()
        a_optimizer.zero_grad()
        alpha_loss.backward()
        a_optimizer.step()
        losses.update({"losses/actor_loss": actor_loss.detach(), "losses/alpha_loss": alpha_loss.detach()})
        losses["losses/alpha"] = log_alpha.exp().detach()

    if agent_steps % args.target_network_frequency == 0:
        soft_update(critic.qf1, critic_target.qf1, args.critic_tau)
        soft_update(critic.qf2, critic_target.qf2, args.critic_tau)
        soft_update(critic.encoder, critic_target.encoder, args.encoder_tau)
    return losses


def network_input(args, frames):
    """The frames (a batch of stacks, as stored) as the networks see them when acting: RAD's translate at the centre,
    the central `crop_size` window in the middle of the `translate_size` canvas (an update's is at random); RAD's crop:
    the central window."""
    central = center_crop(frames, out_size=args.crop_size)
    return central if args.augmentation == "crop" else center_translate(central, out_size=args.translate_size)


def act(actor, args, obs, deterministic, device):
    """The action for one observation of the env: a policy sample, or the policy mean (evaluation)."""
    pixels = network_input(args, torch.as_tensor(obs["pixels"], device=device).unsqueeze(0))
    with torch.no_grad():
        if deterministic:
            action = torch.tanh(actor(pixels)[0])
        else:
            action = actor.get_action(pixels)[0]
    return action[0].cpu().numpy()


if __name__ == "__main__":
    args = presets.cli(Args)  # tyro.cli(Args), its defaults those of --preset
    # TRY NOT TO MODIFY: flags checked, seeds, device, task, envs, replay buffer, records, wandb, --resume (the run's)
    run = TrainingRun(args)
    env, device, replay_buffer = run.env, run.device, run.replay_buffer

    # ALGO LOGIC: the networks and optimizers (make_learner above), for what they see of the frames
    input_shape = network_input(args, torch.zeros(1, *run.obs_shape)).shape[1:]
    learner = make_learner(args, input_shape, run.action_dim, device)
    actor = learner["actor"]
    run.prepare(learner, update)  # the fast path (--channels-last, --bf16), --compile, update() on its batches

    # TRY NOT TO MODIFY: start the game; --resume starts where the checkpoint was taken, between two episodes
    obs = run.start(lambda obs, deterministic: act(actor, args, obs, deterministic, device))  # evaluations: the mean
    while run.training():  # False once the budget is spent
        # ALGO LOGIC: put action logic here
        if run.warming_up():  # before --learning-starts environment steps
            action = env.action_space.sample()
        else:
            action = act(actor, args, obs, deterministic=False, device=device)

        # TRY NOT TO MODIFY: execute the game (--overlap: the update runs meanwhile), save data to the replay buffer
        next_obs, reward, terminated, truncated = run.step(action)
        replay_buffer.add(action, reward, next_obs["pixels"], terminated, truncated)
        obs = next_obs

        # ALGO LOGIC: training: update() from --learning-starts on; a NaN or infinite loss stops the run, saying where
        run.update_when_due()

        # TRY NOT TO MODIFY: start the next episode (in the replay buffer too); between two, a checkpoint when due
        if terminated or truncated:
            obs = run.next_episode()

        # TRY NOT TO MODIFY: evaluate the policy mean on the eval env at every --eval-every env steps and at the budget
        run.evaluate_when_due()

    run.close()  # the envs and records closed, the replay ring deleted (checkpoint.pt stays), where the results are
