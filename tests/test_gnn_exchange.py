"""robot_node.gnn_exchange: the per-robot round/hop state machine equals staged_forward exactly
and the batched LPAC network to 1e-5, whatever order packets arrive in (pure, no ROS)."""
import random

import numpy as np
import pytest
import torch

from robot_node.gnn_exchange import (MODE_DELAYED, DelayedExchange, GnnExchange, Packet, neighbour_set,
                                     subscription_targets)
from robot_node.lpac import LpacPolicy, delayed_forward, delayed_staged_forward, staged_forward
from world_sim.config import ConfigError, load_config, subscription_margin_m
from world_sim.weights_timing import weights_for_step
from world_sim.world import comm_adjacency

CFG = load_config(None, {"world.size_m": 256.0, "sensing.local_map_px": 128, "sensing.cnn_map_px": 16,
                         "comm.comm_radius_m": 96.0, "robots.num_robots": 7})


def _swarm(seed=0):
    torch.manual_seed(seed)
    policy = LpacPolicy.new(CFG)
    # Non-trivial BatchNorm statistics so eval-mode perception is not an identity.
    for m in policy.net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
    rng = np.random.default_rng(seed)
    pos = np.empty((7, 2))
    pos[:4] = [60.0, 60.0] + rng.uniform(-45, 45, size=(4, 2))    # a cluster (a chain at worst)
    pos[4], pos[5] = [5.0, 250.0], [65.0, 230.0]                  # a pair
    pos[6] = [250.0, 250.0]                                       # far corner: isolated
    images = rng.normal(size=(7, 4, 16, 16)).astype(np.float32)
    return policy, pos, images


def _run_exchange(policy, pos, images, order_seed):
    """Every robot runs its own GnnExchange; packets are delivered one at a time in random order."""
    n = len(pos)
    positions = {i: pos[i] for i in range(n)}
    net = policy.net
    ex = []
    with torch.no_grad():
        for i in range(n):
            x0 = net.perception(torch.from_numpy(images[i:i + 1]))[0]
            nb = neighbour_set(i, pos[i], positions, CFG.comm.comm_radius_m)
            ex.append(GnnExchange(net, i, 5, pos[i], nb, x0, CFG.comm.comm_radius_m))
    rnd = random.Random(order_seed)
    queue = []
    for e in ex:
        queue += [(j, p) for p in e.start() for j in e.neighbours]     # send to in-range peers only
    while queue:
        k = rnd.randrange(len(queue))
        to, pkt = queue.pop(k)
        for p in ex[to].receive(pkt):
            queue += [(j, p) for j in ex[to].neighbours]
    assert all(e.done for e in ex), [(e.layer, e.hop, e.missing()) for e in ex]
    with torch.no_grad():
        return torch.stack([e.action() for e in ex]), ex


@pytest.mark.parametrize("order_seed", [0, 1, 2])
def test_exchange_equals_staged_and_batched(order_seed):
    policy, pos, images = _swarm()
    adj = comm_adjacency(pos, CFG.comm.comm_radius_m)
    assert adj[4, 5] and not adj[6].any() and adj[:4].sum() > 2     # isolated robot, a pair, a cluster
    actions, ex = _run_exchange(policy, pos, images, order_seed)
    with torch.no_grad():
        staged = staged_forward(policy.net, torch.from_numpy(images), adj)
        batched = policy.net(torch.from_numpy(images)[None], torch.from_numpy(adj)[None])[0]
    assert torch.equal(actions, staged), (actions - staged).abs().max()
    torch.testing.assert_close(actions, batched, atol=1e-5, rtol=0)
    v = policy._to_velocity(actions)
    np.testing.assert_allclose(v, policy.act_batched(images, adj), atol=1e-5, rtol=0)
    rounds = CFG.model.gnn_layers * CFG.model.gnn_hops
    for i, e in enumerate(ex):
        assert e.used == rounds * adj[i].sum() and sum(e.dropped.values()) == 0


def test_all_in_range():
    policy, pos, images = _swarm(1)
    pos = 128.0 + np.random.default_rng(3).uniform(-30, 30, size=(7, 2))
    adj = comm_adjacency(pos, CFG.comm.comm_radius_m)
    assert adj.sum() == 7 * 6
    actions, _ = _run_exchange(policy, pos, images, 0)
    with torch.no_grad():
        batched = policy.net(torch.from_numpy(images)[None], torch.from_numpy(adj)[None])[0]
    torch.testing.assert_close(actions, batched, atol=1e-5, rtol=0)


def test_packets_are_checked_and_counted():
    policy, pos, images = _swarm()
    net = policy.net
    x0 = torch.zeros(CFG.model.cnn_feature_dim)
    own = np.array([100.0, 100.0])
    e = GnnExchange(net, 0, 3, own, [1, 2], x0, 96.0)
    first = e.start()
    assert [(p.layer, p.hop, p.degree) for p in first] == [(0, 0, 2)]
    ok = np.ones(CFG.model.cnn_feature_dim, np.float32)
    near = own + [50.0, 0.0]
    assert e.receive(Packet(1, 2, 0, 0, 1, near, ok)) == []                 # previous step
    assert e.receive(Packet(3, 3, 0, 0, 1, near, ok)) == []                 # not a neighbour
    assert e.receive(Packet(1, 3, 0, 0, 1, own + [96.0, 0.1], ok)) == []    # just beyond r_c
    assert e.receive(Packet(1, 3, 0, 0, 1, near, ok[:5])) == []             # wrong width
    assert e.receive(Packet(1, 3, 9, 0, 1, near, ok)) == []                 # no such layer
    assert dict(e.dropped) == {"wrong_step": 1, "not_neighbour": 1, "out_of_range": 1, "malformed": 1,
                               "bad_round": 1}
    assert e.receive(Packet(1, 3, 0, 0, 1, own + [96.0, 0.0], ok)) == []    # exactly r_c: in range
    assert e.missing() == [2]
    out = e.receive(Packet(2, 3, 0, 0, 2, near, ok))
    assert [(p.layer, p.hop) for p in out] == [(0, 1)]
    expected = ok / np.sqrt(2 * 1) + ok / np.sqrt(2 * 2)
    np.testing.assert_array_equal(out[0].features, expected.astype(np.float32))
    assert e.receive(Packet(2, 3, 0, 0, 2, near, ok)) == [] and e.dropped["duplicate"] == 1
    assert e.used == 2


def test_a_neighbour_silent_for_two_rounds_is_left_out_of_the_rest_of_the_step():
    """silent_rounds 2: robot 2 misses rounds (0,0) and (0,1); from then on robot 0 completes each round
    with robot 1 alone, and a packet of robot 2 that comes later is dropped as late, never used."""
    policy, _, _ = _swarm()
    width = CFG.model.cnn_feature_dim
    own, near = np.array([100.0, 100.0]), np.array([150.0, 100.0])
    e = GnnExchange(policy.net, 0, 3, own, [1, 2], torch.zeros(width), 96.0, silent_rounds=2)
    e.start()
    ok = np.ones(width, np.float32)
    e.receive(Packet(1, 3, 0, 0, 2, near, ok))
    assert e.missing() == [2] and e.give_up_round() and e.silent == set()        # one miss: still waited for
    e.receive(Packet(1, 3, 0, 1, 2, near, e._hops[-1].numpy()))
    assert e.missing() == [2]
    e.give_up_round()
    assert e.silent == {2} and e.missing() == [1]        # two in a row: left out, only robot 1 waited for
    assert e.receive(Packet(2, 3, 0, 2, 2, near, ok)) == [] and e.dropped["late"] == 1
    rounds = sum(g.hops for g in policy.net.gnn)
    k = 2
    while not e.done:                                     # robot 1 alone completes every later round
        layer, hop = e.layer, e.hop
        out = e.receive(Packet(1, 3, layer, hop, 2, near, e._hops[-1].numpy().copy()))
        assert (e.layer, e.hop) != (layer, hop) and out is not None
        k += 1
    assert k == rounds and e.missing_links == {2: rounds} and e.used == rounds


def test_isolated_robot_needs_no_packet():
    policy, _, _ = _swarm()
    e = GnnExchange(policy.net, 0, 0, np.zeros(2), [], torch.ones(CFG.model.cnn_feature_dim), 96.0)
    assert e.start() == [] and e.done and e.features.shape == (CFG.model.gnn_hidden_dim,)


def test_neighbour_and_subscription_sets():
    pos = {0: np.array([0.0, 0.0]), 1: np.array([96.0, 0.0]), 2: np.array([96.5, 0.0]),
           3: np.array([97.1, 0.0]), 4: np.array([10.0, 10.0])}
    assert neighbour_set(0, pos[0], pos, 96.0) == [1, 4]
    assert neighbour_set(0, pos[0], pos, 96.0, live={0, 2, 4}) == [4]
    assert subscription_targets(0, pos[0], pos, 96.0, 1.0) == {1, 2, 4}
    assert subscription_targets(0, pos[0], pos, 96.0, 1.0, live={0, 1, 3}) == {1}
    # agrees with the batched adjacency
    p = np.stack([pos[i] for i in range(5)])
    adj = comm_adjacency(p, 96.0)
    for i in range(5):
        assert neighbour_set(i, p[i], pos, 96.0) == np.flatnonzero(adj[i]).tolist()


@pytest.mark.parametrize("lead", [1, 12])
def test_a_peer_closing_at_full_speed_is_subscribed_lead_steps_before_it_is_in_range(lead):
    """runtime.subscription_lead_steps: DDS gets that many steps to match a new /<peer>/gnn subscription (a
    transient-local late joiner can wait up to a heartbeat period, 3 s, for the history) before the
    peer's first packet is needed.  Two robots head for each other at full speed from beyond the margin."""
    cfg = load_config(None, {"runtime.subscription_lead_steps": lead})
    r_c, v = cfg.comm.comm_radius_m, cfg.dynamics.max_speed_m_per_s * cfg.dynamics.dt_s
    margin = subscription_margin_m(cfg)
    assert margin == lead * 2 * v
    a, b = np.array([0.0, 0.0]), np.array([r_c + margin + 3.7 * v, 0.0])
    subscribed_at = in_range_at = None
    for step in range(2 * lead + 10):
        pos = {0: a, 1: b}
        if subscribed_at is None and subscription_targets(0, a, pos, r_c, margin) == {1}:
            subscribed_at = step
        if in_range_at is None and neighbour_set(0, a, pos, r_c) == [1]:
            in_range_at = step
        a, b = a + [v, 0.0], b - [v, 0.0]
    assert subscribed_at is not None and in_range_at is not None
    assert in_range_at - subscribed_at >= lead
    with pytest.raises(ConfigError, match="subscription_lead_steps"):
        load_config(None, {"runtime.subscription_lead_steps": 0})


def test_weights_for_step():
    w0, w1, w2 = np.array([0.5, 0.5]), np.array([0.7, 0.3]), np.array([0.9, 0.1])
    ups = {0: (0, w0)}
    assert weights_for_step(ups, 0, 10) is w0 and weights_for_step(ups, 9, 10) is w0
    assert weights_for_step(ups, 10, 10) is None                  # lockstep: update 1 is due at step 10
    assert weights_for_step(ups, 10, 10, lockstep=False) is w0    # real time: latest it has
    ups[1] = (10, w1)
    assert weights_for_step(ups, 10, 10) is w1 and weights_for_step(ups, 19, 10) is w1
    assert weights_for_step(ups, 9, 10) is w0                     # the later update does not hold yet
    ups[2] = (20, w2)
    assert weights_for_step(ups, 25, 10) is w2
    assert weights_for_step({}, 0, 10) is None


def test_lost_packet_round_proceeds_with_the_links_that_arrived():
    """A round given up on (lost packet) sums only what arrived; the late packet is then dropped."""
    policy, _, _ = _swarm()
    width = CFG.model.cnn_feature_dim
    own, near = np.array([100.0, 100.0]), np.array([150.0, 100.0])
    e = GnnExchange(policy.net, 0, 3, own, [1, 2], torch.zeros(width), 96.0)
    e.start()
    ones = np.ones(width, np.float32)
    assert e.receive(Packet(1, 3, 0, 0, 1, near, ones)) == []
    out = e.give_up_round()                  # robot 2's packet of round (0, 0) was lost
    assert [(p.layer, p.hop) for p in out] == [(0, 1)]
    np.testing.assert_array_equal(out[0].features, (ones / np.sqrt(2 * 1)).astype(np.float32))
    assert e.missing_links == {2: 1}
    assert e.receive(Packet(2, 3, 0, 0, 2, near, ones)) == [] and e.dropped["late"] == 1
    # the next round still waits for both
    assert e.receive(Packet(1, 3, 0, 1, 1, near, ones)) == [] and e.missing() == [2]


def test_delayed_exchange_equals_batched_over_steps():
    """Each robot's DelayedExchange (one packet per neighbour per step) equals delayed_forward to 1e-5,
    and delayed_staged_forward (the in-process lpac_delayed_staged) bit for bit."""
    policy, pos, images = _swarm(2)
    net = policy.net
    rng = np.random.default_rng(4)
    previous_batched, previous, previous_staged = None, [None] * 7, None
    r_c = CFG.comm.comm_radius_m
    for step in range(3):
        p = pos + rng.uniform(-3, 3, size=pos.shape)
        adj = comm_adjacency(p, r_c)
        imgs = images + rng.normal(scale=0.1, size=images.shape).astype(np.float32)
        with torch.no_grad():
            batched, previous_batched = delayed_forward(net, torch.from_numpy(imgs), torch.from_numpy(adj),
                                                        previous_batched)
            positions = {i: p[i] for i in range(7)}
            ex = [DelayedExchange(net, i, step, p[i], neighbour_set(i, p[i], positions, r_c),
                                  net.perception(torch.from_numpy(imgs[i:i + 1]))[0], r_c, previous[i])
                  for i in range(7)]
        sent = {i: e.start() for i, e in enumerate(ex)}
        assert all(pk.mode == MODE_DELAYED for pks in sent.values() for pk in pks)
        assert sent[6] == [] and ex[6].done                    # isolated: nothing to send or wait for
        for i, pks in sorted(sent.items(), reverse=True):
            for pk in pks:
                for j in ex[i].neighbours:
                    ex[j].receive(pk)
        assert all(e.done for e in ex)
        with torch.no_grad():
            actions = torch.stack([e.action() for e in ex])
            torch.testing.assert_close(actions, batched, atol=1e-5, rtol=0)
            staged, previous_staged = delayed_staged_forward(net, torch.from_numpy(imgs), adj, previous_staged)
        assert torch.equal(actions, staged), (step, (actions - staged).abs().max())
        previous = [e.sent for e in ex]
        assert ex[0].receive(sent[1][0]) == [] and ex[0].dropped["duplicate"] == 1


def test_delayed_exchange_checks_packets_and_gives_up():
    policy, _, _ = _swarm()
    net = policy.net
    own, near = np.array([100.0, 100.0]), np.array([150.0, 100.0])
    e = DelayedExchange(net, 0, 4, own, [1, 2], torch.zeros(CFG.model.cnn_feature_dim), 96.0)
    assert len(e.start()) == 1 and not e.done
    good = np.zeros(e.width, np.float32)
    assert e.receive(Packet(1, 4, 0, 0, 1, near, good[:10], MODE_DELAYED)) == []          # wrong length
    bad = good.copy()
    bad[3] = np.nan
    assert e.receive(Packet(1, 4, 0, 0, 1, near, bad, MODE_DELAYED)) == []                # NaN
    assert e.receive(Packet(1, 4, 0, 0, 1, near, good)) == []                             # exact-mode packet
    assert dict(e.dropped) == {"malformed": 2, "wrong_mode": 1}
    assert e.receive(Packet(1, 4, 0, 0, 1, near, good, MODE_DELAYED)) == [] and e.missing() == [2]
    e.give_up_round()
    assert e.done and e.used == 1 and e.missing_links == {2: 1}


def test_the_packet_range_test_is_comm_adjacencys_on_and_near_the_border():
    """A packet's sender is in range exactly when comm_adjacency says so, also at d = r_c to the last bit."""
    from robot_node.gnn_exchange import _squared_distance
    rng = np.random.default_rng(8)
    r = 96.0
    for _ in range(4000):
        p = rng.uniform(0, 1024, 2)
        angle = rng.uniform(0, 2 * np.pi)
        q = p + r * np.array([np.cos(angle), np.sin(angle)]) * (1 + rng.choice([-1, 0, 1]) * 1e-16)
        if rng.random() < 0.3:
            q = p + np.array([r, 0.0]) * rng.choice([1.0, -1.0])    # exactly on the border
        adjacent = bool(comm_adjacency(np.array([q, p]), r)[0, 1])
        assert (_squared_distance(q, p) <= r * r) == adjacent
        assert (_squared_distance(p, q) <= r * r) == adjacent
