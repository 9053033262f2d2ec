"""Unit tests of the method inside the agent files: RAL's residual policy, ODL's encoder, the critic's inputs."""

from __future__ import annotations

import pytest
import torch
from torch.distributions import Independent, Normal, TransformedDistribution
from torch.distributions.transforms import TanhTransform

RESACT = ("sac_pixel_resact", "rad_resact", "deepmdp_resact", "deeprad_resact")
OBS_SHAPE = (6, 20, 20)  # frame stack 2 of 20x20 frames: small, and every conv output stays positive
ACTION_DIM, FEATURE_DIM, HIDDEN_DIM, BATCH = 3, 8, 32, 16


def inputs(dtype=torch.float32, seed=0):
    """A batch of o_t, o_{t-1} (pixel values in [0, 255]) and a_{t-1} in (-1, 1)."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.randint(0, 256, (BATCH, *OBS_SHAPE), generator=g).to(dtype)
    prev_obs = torch.randint(0, 256, (BATCH, *OBS_SHAPE), generator=g).to(dtype)
    prev_action = torch.rand(BATCH, ACTION_DIM, generator=g, dtype=dtype) * 1.8 - 0.9
    return obs, prev_obs, prev_action


def make_actor(module, odl=True, ral=True, seed=0):
    torch.manual_seed(seed)
    return module.Actor(OBS_SHAPE, ACTION_DIM, FEATURE_DIM, HIDDEN_DIM, odl, ral)


@pytest.mark.parametrize("name", RESACT)
def test_ral_log_prob_is_the_change_of_variables_density(agent, name):
    """log pi(a_t) = log N(atanh a_t; a_{t-1} + delta_mean, std) - sum log(1 - a_t^2), computed independently."""
    m = agent(name)
    actor = make_actor(m).double()  # float64, so that atanh(a_t) recovers the pre-tanh sample accurately
    obs, prev_obs, prev_action = inputs(torch.float64)
    torch.manual_seed(1)
    action, log_prob, mean_action = actor.get_action(obs, prev_obs, prev_action)

    # the residual head's raw outputs, and the log-std squashing, recomputed outside Actor.forward
    z = actor.encoder(obs, prev_obs)
    delta_mean, raw_log_std = actor.trunk(torch.cat([z, prev_action], dim=1)).chunk(2, dim=-1)
    log_std = m.LOG_STD_MIN + 0.5 * (m.LOG_STD_MAX - m.LOG_STD_MIN) * (torch.tanh(raw_log_std) + 1)
    u = torch.atanh(action)
    log_det_jacobian = torch.log(1 - action.pow(2)).sum(-1)  # da/du = 1 - tanh(u)^2, a diagonal Jacobian
    expected = Normal(prev_action + delta_mean, log_std.exp()).log_prob(u).sum(-1) - log_det_jacobian
    # the agents add 1e-6 inside the log (as CleanRL, RAD and the official code do): a bias of ~1e-6 / (1 - a^2)
    torch.testing.assert_close(log_prob.squeeze(-1), expected, atol=1e-4, rtol=0)

    # and the same density from torch.distributions' own tanh transform
    squashed = TransformedDistribution(
        Independent(Normal(prev_action + delta_mean, log_std.exp()), 1), [TanhTransform()]
    )
    torch.testing.assert_close(log_prob.squeeze(-1), squashed.log_prob(action), atol=1e-4, rtol=0)
    torch.testing.assert_close(mean_action, torch.tanh(prev_action + delta_mean))


@pytest.mark.parametrize("name", RESACT)
def test_zero_residual_gives_tanh_of_the_previous_action(agent, name):
    """delta = 0 at the mean gives a_t = tanh(a_{t-1}) (the paper's form; not a_{t-1})."""
    m = agent(name)
    actor = make_actor(m)
    head = actor.trunk[-1]
    with torch.no_grad():  # the rows of the mean half of the last layer: delta's mean is 0 for every input
        head.weight[:ACTION_DIM] = 0.0
        head.bias[:ACTION_DIM] = 0.0
    obs, prev_obs, prev_action = inputs()
    mean, _ = actor(obs, prev_obs, prev_action)
    torch.testing.assert_close(torch.tanh(mean), torch.tanh(prev_action))
    _, _, mean_action = actor.get_action(obs, prev_obs, prev_action)
    torch.testing.assert_close(mean_action, torch.tanh(prev_action))
    assert not torch.allclose(mean_action, prev_action)


@pytest.mark.parametrize("name", RESACT)
def test_ral_off_reads_no_previous_action(agent, name):
    """--no-ral: the actor's MLP reads z_t only, and a_{t-1} changes nothing."""
    actor = make_actor(agent(name), ral=False)
    assert actor.trunk[0].in_features == FEATURE_DIM
    obs, prev_obs, prev_action = inputs()
    torch.testing.assert_close(actor(obs, prev_obs, prev_action)[0], actor(obs, prev_obs, -prev_action)[0])
    assert make_actor(agent(name)).trunk[0].in_features == FEATURE_DIM + ACTION_DIM


@pytest.mark.parametrize("name", RESACT)
def test_odl_encoders_have_separate_parameters(agent, name):
    m = agent(name)
    torch.manual_seed(0)
    critic = m.Critic(OBS_SHAPE, ACTION_DIM, FEATURE_DIM, HIDDEN_DIM, True)  # initialised as in the agent
    encoder = critic.encoder
    assert encoder.prev_convs is not None  # ODL's stack on o_{t-1}
    ids = {id(p) for p in encoder.convs.parameters()}
    prev_ids = {id(p) for p in encoder.prev_convs.parameters()}
    assert ids and prev_ids and not ids & prev_ids
    storage = {p.untyped_storage().data_ptr() for p in encoder.convs.parameters()}
    assert not storage & {p.untyped_storage().data_ptr() for p in encoder.prev_convs.parameters()}
    assert all(not torch.equal(a.weight, b.weight) for a, b in zip(encoder.convs, encoder.prev_convs))  # own init


@pytest.mark.parametrize("name", RESACT)
def test_odl_difference_is_zero_for_identical_inputs_with_copied_weights(agent, name):
    m = agent(name)
    torch.manual_seed(0)
    encoder = m.Critic(OBS_SHAPE, ACTION_DIM, FEATURE_DIM, HIDDEN_DIM, True).encoder
    obs, prev_obs, _ = inputs()
    assert encoder.forward_conv(obs, obs).abs().sum() > 0  # independent weights: the same input differs
    encoder.prev_convs.load_state_dict(encoder.convs.state_dict())
    difference = encoder.forward_conv(obs, obs)
    assert difference.shape[0] == BATCH and torch.count_nonzero(difference) == 0
    assert torch.count_nonzero(encoder.forward_conv(obs, prev_obs)) > 0
    z = encoder(obs, prev_obs)  # FC + LayerNorm, no tanh: values outside [-1, 1] are possible
    assert z.shape == (BATCH, FEATURE_DIM)
    torch.testing.assert_close(z.mean(-1), torch.zeros(BATCH), atol=1e-5, rtol=0)


@pytest.mark.parametrize("name", RESACT)
def test_actor_shares_the_critics_conv_stacks_and_its_loss_does_not_train_them(agent, name):
    m = agent(name)
    critic = m.Critic(OBS_SHAPE, ACTION_DIM, FEATURE_DIM, HIDDEN_DIM, True)
    actor = make_actor(m)
    actor.encoder.tie_convs(critic.encoder)
    assert actor.encoder.convs is critic.encoder.convs and actor.encoder.prev_convs is critic.encoder.prev_convs
    obs, prev_obs, prev_action = inputs()
    _, log_prob, _ = actor.get_action(obs, prev_obs, prev_action, detach_encoder=True)
    log_prob.sum().backward()
    assert all(p.grad is None for p in critic.encoder.parameters())
    assert actor.encoder.fc.weight.grad is not None  # the actor's own FC + LayerNorm do learn from its loss


@pytest.mark.parametrize("name", RESACT)
def test_critic_reads_z_and_a_t_only(agent, name):
    """The official code's critic is Q(z_t, a_t): a_{t-1} is no input (only o_{t-1}, through ODL)."""
    m = agent(name)
    critic = m.Critic(OBS_SHAPE, ACTION_DIM, FEATURE_DIM, HIDDEN_DIM, True)
    assert critic.qf1.trunk[0].in_features == FEATURE_DIM + ACTION_DIM
    obs, prev_obs, prev_action = inputs()
    q1, q2 = critic(obs, prev_obs, prev_action)
    assert q1.shape == q2.shape == (BATCH, 1)


@pytest.mark.parametrize("name", RESACT)
def test_odl_off_reads_o_t_only(agent, name):
    """--no-odl: the RAD/CURL encoder on o_t; o_{t-1} changes nothing."""
    m = agent(name)
    critic = m.Critic(OBS_SHAPE, ACTION_DIM, FEATURE_DIM, HIDDEN_DIM, False)
    assert type(critic.encoder) is m.Encoder
    obs, prev_obs, prev_action = inputs()
    torch.testing.assert_close(critic(obs, prev_obs, prev_action)[0], critic(obs, obs, prev_action)[0])


@pytest.mark.parametrize("name", ("sac_pixel", "rad", "deepmdp", "deeprad"))
def test_baseline_encoder_is_rad_curl(agent, name):
    """4 conv 3x3, 32 channels, stride 2 then 1, then FC + LayerNorm without tanh (RAD's output_logits=True)."""
    m = agent(name)
    encoder = m.Critic(OBS_SHAPE, ACTION_DIM, FEATURE_DIM, HIDDEN_DIM).encoder
    convs = list(encoder.convs)
    assert [c.stride for c in convs] == [(2, 2), (1, 1), (1, 1), (1, 1)]
    assert all(c.kernel_size == (3, 3) and c.out_channels == 32 for c in convs)
    side = (OBS_SHAPE[1] - 3) // 2 + 1 - 3 * 2
    assert encoder.fc.in_features == 32 * side * side and isinstance(encoder.ln, torch.nn.LayerNorm)
    obs, _, _ = inputs()
    z = encoder(obs)
    assert z.abs().max() > 1  # no tanh: a LayerNorm output of 8 features reaches beyond 1
    torch.testing.assert_close(z.pow(2).mean(-1), torch.ones(BATCH), atol=1e-3, rtol=0)


@pytest.mark.parametrize("name", ("deepmdp", "deeprad", "deepmdp_resact", "deeprad_resact"))
def test_deepmdp_heads(agent, name):
    """Linear(feat + |A| -> 512) -> LayerNorm -> ReLU -> Linear(out), as the official transition and reward models."""
    model = agent(name).latent_model(FEATURE_DIM, ACTION_DIM, FEATURE_DIM)
    kinds = [type(layer).__name__ for layer in model]
    assert kinds == ["Linear", "LayerNorm", "ReLU", "Linear"]
    assert (model[0].in_features, model[0].out_features, model[3].out_features) == (
        FEATURE_DIM + ACTION_DIM,
        512,
        FEATURE_DIM,
    )


@pytest.mark.parametrize("name", ("sac_pixel", "sac_pixel_resact"))
def test_log_std_bounds_are_rads(agent, name):
    m = agent(name)
    assert (m.LOG_STD_MIN, m.LOG_STD_MAX) == (-10, 2)


@pytest.mark.parametrize("name", ("rad", "rad_resact", "deeprad", "deeprad_resact"))
def test_rad_acts_on_the_central_window_placed_as_its_augmentation_places_it(agent, name):
    """Acting and evaluation see what an update sees, without the randomness: translate puts the central --crop-size
    window in the middle of a zero --translate-size canvas; crop (RAD's cartpole reading) is the central window."""
    module = agent(name)
    frames = torch.randint(0, 256, (2, 9, 36, 36), dtype=torch.uint8)
    central = frames[..., 2:34, 2:34]
    crop = module.network_input(module.Args(augmentation="crop", crop_size=32, translate_size=40), frames)
    assert torch.equal(crop, central)
    translate = module.network_input(module.Args(crop_size=32, translate_size=40), frames)
    assert translate.shape == (2, 9, 40, 40) and torch.equal(translate[..., 4:36, 4:36], central)
    assert translate.sum() == central.sum()  # the rest of the canvas is zeros
