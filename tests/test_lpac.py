"""LPAC model: per-robot staged inference equals the batched network; checkpoints; inputs."""
import numpy as np
import pytest
import torch

from robot_node.lpac import (CheckpointError, LpacNet, LpacPolicy, delayed_forward, delayed_robot_step,
                             delayed_staged_forward, neighbour_sum,
                             pack_delayed, retain_freed_memory, shift_operator, staged_forward, unpack_delayed,
                             widen_to)
from robot_node.perception import (MapChannelCache, area_downsample, dihedral, neighbour_channels, num_channels,
                                   perception_input, swarm_inputs)
from robot_node.registry import DEFAULT_MODEL
from world_sim.config import Config
from world_sim.sensing import ObservationMaps, position_to_pixel, sense
from world_sim.world import comm_adjacency


def random_graph(rng, n, p=0.3):
    a = rng.random((n, n)) < p
    a = np.triu(a, 1)
    a = a | a.T
    a[0, :] = a[:, 0] = False          # one isolated robot
    return a


@pytest.mark.parametrize("n", [1, 2, 9])
def test_staged_equals_batched(n):
    torch.manual_seed(0)
    cfg = Config()
    net = LpacNet(cfg.model, cfg.sensing.cnn_map_px).eval()
    rng = np.random.default_rng(n)
    x = torch.from_numpy(rng.normal(size=(n, 4, 32, 32)).astype(np.float32))
    adj = random_graph(rng, n)
    with torch.no_grad():
        batched = net(x[None], torch.from_numpy(adj)[None])[0]
        staged = staged_forward(net, x, adj)
    torch.testing.assert_close(staged, batched, atol=1e-5, rtol=1e-5)


def test_delayed_per_robot_equals_batched_as_the_graph_changes():
    """The delayed filter run robot by robot (one packet of last step's hop values per neighbour, packed
    and unpacked as on the wire) equals the batched delayed_forward, step after step;
    delayed_staged_forward is that loop, bit for bit."""
    torch.manual_seed(2)
    cfg = Config()
    net = LpacNet(cfg.model, 16).eval()
    rng = np.random.default_rng(5)
    n = 7
    previous, sent_by, staged_previous = None, None, None
    with torch.no_grad():
        for t in range(4):
            x = torch.from_numpy(rng.normal(size=(n, 4, 16, 16)).astype(np.float32))
            adj = random_graph(rng, n, p=0.5)
            batched, previous = delayed_forward(net, x, torch.from_numpy(adj), previous)
            deg = adj.sum(1)
            outs, sent = [], []
            for i in range(n):
                received = [(unpack_delayed(net, sent_by[j]) if sent_by is not None else
                             [torch.zeros(g.hops, g.taps[0].in_features) for g in net.gnn], int(deg[j]))
                            for j in np.flatnonzero(adj[i])]
                a, s = delayed_robot_step(net, net.perception(x[i:i + 1])[0], int(deg[i]), received)
                outs.append(a)
                sent.append(pack_delayed(s))
            sent_by = sent
            torch.testing.assert_close(torch.stack(outs), batched, atol=1e-5, rtol=1e-5)
            staged, staged_previous = delayed_staged_forward(net, x, adj, staged_previous)
            assert torch.equal(staged, torch.stack(outs)), t
            assert all(np.array_equal(pack_delayed(s), p) for s, p in zip(staged_previous, sent)), t
    with pytest.raises(ValueError, match="delayed GNN packet has 3 features"):
        unpack_delayed(net, np.zeros(3, np.float32))


def test_delayed_filter_reaches_the_exact_one_on_a_static_scene():
    """Constant inputs on a fixed graph: after L x K steps every delayed hop value is the exact one."""
    torch.manual_seed(3)
    cfg = Config()
    net = LpacNet(cfg.model, 16).eval()
    rng = np.random.default_rng(6)
    x = torch.from_numpy(rng.normal(size=(8, 4, 16, 16)).astype(np.float32))
    adj = torch.from_numpy(random_graph(rng, 8, p=0.5))
    rounds = cfg.model.gnn_layers * cfg.model.gnn_hops
    with torch.no_grad():
        exact = net(x[None], adj[None])[0]
        previous = None
        for t in range(rounds + 1):
            delayed, previous = delayed_forward(net, x, adj, previous)
            if t == 0:
                assert (delayed - exact).abs().max() > 1e-3      # not exact before the values travel
    torch.testing.assert_close(delayed, exact, atol=1e-5, rtol=1e-5)


def test_batched_graphs_are_independent():
    torch.manual_seed(1)
    cfg = Config()
    net = LpacNet(cfg.model, 32).eval()
    rng = np.random.default_rng(3)
    x = torch.randn(3, 6, 4, 32, 32)
    adj = torch.from_numpy(np.stack([random_graph(rng, 6) for _ in range(3)]))
    with torch.no_grad():
        together = net(x, adj)
        alone = torch.cat([net(x[b:b + 1], adj[b:b + 1]) for b in range(3)])
    torch.testing.assert_close(together, alone, atol=1e-5, rtol=1e-5)


def test_shift_operator_is_symmetric_normalised_adjacency():
    a = torch.tensor([[0, 1, 1], [1, 0, 0], [1, 0, 0]], dtype=torch.bool)
    s = shift_operator(a)
    expected = torch.tensor([[0, 1 / np.sqrt(2), 1 / np.sqrt(2)], [1 / np.sqrt(2), 0, 0], [1 / np.sqrt(2), 0, 0]])
    torch.testing.assert_close(s, expected.float())
    assert shift_operator(torch.zeros(2, 2, dtype=torch.bool)).abs().sum() == 0


def test_checkpoint_round_trip_and_errors(tmp_path):
    cfg = Config()
    policy = LpacPolicy.new(cfg)
    policy.net.action_std.fill_(0.7)
    path = tmp_path / "m.pt"
    policy.save(path, {"note": "test"})
    loaded = LpacPolicy.load(path, cfg)
    assert loaded.meta == {"note": "test"} and float(loaded.net.action_std[0]) == pytest.approx(0.7)
    rng = np.random.default_rng(0)
    x, adj = rng.normal(size=(5, 4, 32, 32)).astype(np.float32), random_graph(rng, 5)
    np.testing.assert_allclose(loaded.act_batched(x, adj), policy.act_batched(x, adj), atol=1e-6)
    np.testing.assert_allclose(loaded.act_staged(x, adj), loaded.act_batched(x, adj), atol=1e-5)
    with pytest.raises(CheckpointError, match="model.gnn_hidden_dim: checkpoint 512 vs config 64"):
        LpacPolicy.load(path, cfg.replace(**{"model.gnn_hidden_dim": 64}))
    with pytest.raises(CheckpointError, match="comm.comm_radius_m"):
        LpacPolicy.load(path, cfg.replace(**{"comm.comm_radius_m": 192.0}))
    with pytest.raises(CheckpointError, match="does not exist"):
        LpacPolicy.load(tmp_path / "none.pt", cfg)
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="unreadable or corrupt"):
        LpacPolicy.load(tmp_path / "bad.pt", cfg)


def test_velocities_respect_max_speed():
    policy = LpacPolicy.new(Config())
    policy.net.action_std.fill_(100.0)
    v = policy.act_batched(np.random.default_rng(0).normal(size=(4, 4, 32, 32)), np.ones((4, 4), bool) ^ np.eye(4, dtype=bool))
    assert (np.linalg.norm(v, axis=1) <= 1.0 + 1e-9).all()


def test_perception_channels():
    cfg = Config().replace(**{"world.size_m": 512.0})
    fields = np.random.default_rng(0).random((2, 512, 512)) / 512 ** 2
    maps = ObservationMaps(2, 512, cfg.sensing.local_map_px // 2)
    maps.integrate(sense(fields, np.array([10, 300]), 64))
    pos = np.array([10.5, 300.5])
    img = perception_input(maps, pos, np.array([[60.5, 300.5], [10.5, 100.0]]), np.array([2.0, 2.0]), cfg)
    assert img.shape == (4, 32, 32) and img.dtype == np.float32
    # Channel 0: lambda-normalised importance, area-averaged, in units of the uniform density.
    crop, _ = maps.crop(np.array([0.5, 0.5]), np.array([10, 300]), 256)
    np.testing.assert_allclose(img[0], area_downsample(crop, 32) * 512 ** 2, rtol=1e-5)
    # Channel 1: the robot at x = 10 m has seen 22 columns of outside world.
    assert img[1].max() > 0 and img[1][:, 20:].max() == 0
    # Channels 2-3: neighbour 50 m to the east, scaled by r_c = 256, at its pixel.
    assert img[2].sum() == pytest.approx(50 / 256 + 0.0) and img[3].sum() == pytest.approx(-200.5 / 256)
    ch = neighbour_channels(np.array([[50.0, 0.0]]), 256.0, 32)
    r, c = np.argwhere(ch[0] != 0)[0]
    assert (r, c) == (16, int((50 / 256 + 1) * 16))
    # Channels 4-5 (fine_map_px 64): channels 0-1 of the centred 64 px crop, 2 px per CNN pixel.
    fine = perception_input(maps, pos, np.array([[60.5, 300.5]]), np.array([2.0, 2.0]),
                            cfg.replace(**{"sensing.fine_map_px": 64}))
    assert fine.shape == (6, 32, 32) and fine.dtype == np.float32
    np.testing.assert_array_equal(fine[:4], perception_input(maps, pos, np.array([[60.5, 300.5]]), np.array([2.0, 2.0]),
                                                             cfg))
    crop, bnd = maps.crop(np.array([0.5, 0.5]), np.array([10, 300]), 64)
    np.testing.assert_allclose(fine[4], area_downsample(crop, 32) * 512 ** 2, rtol=1e-5)
    np.testing.assert_array_equal(fine[5], area_downsample(bnd, 32))
    assert fine[5][:, :11].min() == 1.0 and fine[5][:, 11:].max() == 0      # 22 px of outside = 11 CNN pixels
    assert fine[4].max() > 0 and fine[4][:, :11].max() == 0


def numpy_block_mean(image, out_px):
    """The reference area average: numpy's float32 mean over the blocks."""
    b = image.shape[-1] // out_px
    return image.reshape(*image.shape[:-2], out_px, b, out_px, b).mean(axis=(-3, -1))


@pytest.mark.parametrize("block", [1, 2, 3, 7, 8, 9, 16, 17, 64, 128])
def test_area_downsample_has_the_bits_of_numpys_block_mean(block):
    rng = np.random.default_rng(block)
    for out_px in (2, 3, 32 if block <= 16 else 4):
        side = block * out_px
        # Wide dynamic range and both signs: any other order of the additions shows.
        img = (rng.standard_normal((3, side, side)) * np.exp(rng.uniform(-30, 30, (3, side, side)))).astype(np.float32)
        np.testing.assert_array_equal(area_downsample(img, out_px), numpy_block_mean(img, out_px))
        np.testing.assert_array_equal(area_downsample(img[1], out_px), numpy_block_mean(img[1], out_px))
        big = np.zeros((side + 3, side + 5), np.float32)
        big[1:-2, 2:-3] = img[0]
        view = big[1:-2, 2:-3]                                   # strided, as read from a map in place
        np.testing.assert_array_equal(area_downsample(view, out_px), numpy_block_mean(img[0], out_px))
    zeros = np.full((2 * block, 2 * block), -0.0, np.float32)
    assert not np.signbit(area_downsample(zeros, 2)).any()       # numpy's sum starts from +0


def reference_input(maps, position_m, neighbours_m, lam, cfg):
    """The definition of a robot's input: the crops of ObservationMaps.crop, numpy's block mean."""
    w = lam / lam.sum()
    pixel = position_to_pixel(position_m, cfg.world.resolution_m_per_px, cfg.world.size_px)
    out = np.empty((num_channels(cfg), 32, 32), np.float32)
    for channels, size in (((0, 1), cfg.sensing.local_map_px), ((4, 5), cfg.sensing.fine_map_px)):
        if size:
            imp, bnd = maps.crop(w, pixel, size)
            out[channels[0]] = numpy_block_mean(imp, 32) * cfg.world.size_m ** 2
            out[channels[1]] = numpy_block_mean(bnd, 32)
    out[2:4] = neighbour_channels(neighbours_m - position_m, cfg.comm.comm_radius_m, 32)
    return out


@pytest.mark.parametrize("fine_map_px", [0, 32, 64])
def test_swarm_inputs_equal_each_robots_own_input_bit_for_bit_step_after_step(fine_map_px):
    """The batched inputs (cached map channels, one deposit of every neighbour) are each robot's own
    ``perception_input`` (the robot node's), and the definition, while robots move or stay, maps
    change under a robot that stays, and the weights change; with a fine crop or without."""
    cfg = Config().replace(**{"world.size_m": 512.0, "sensing.fine_map_px": fine_map_px})
    rng = np.random.default_rng(4)
    fields = (rng.random((2, 512, 512)) / 512 ** 2).astype(np.float32)
    n = 6
    pos = rng.uniform(20.0, 490.0, (n, 2))
    pos[0] = [3.2, 509.9]                       # in a corner: a boundary channel
    maps = [ObservationMaps(2, 512, cfg.sensing.local_map_px // 2) for _ in range(n)]
    cache, lam = MapChannelCache(), np.array([1.0, 0.0])
    for step in range(6):
        moving = rng.random(n) < 0.5 if step else np.ones(n, bool)
        pos[moving] = np.clip(pos[moving] + rng.uniform(-4.0, 4.0, (moving.sum(), 2)), 0.0, 511.9)
        for i in np.flatnonzero(moving):
            maps[i].integrate(sense(fields, position_to_pixel(pos[i], 1.0, 512), 64))
        if step == 3:
            lam = np.array([0.3, 0.7])
        if step == 4:                           # new map content around a robot that stays
            maps[2].integrate(sense(fields, position_to_pixel(pos[2], 1.0, 512) + 40, 64))
        adj = comm_adjacency(pos, cfg.comm.comm_radius_m)
        own = np.stack([perception_input(maps[i], pos[i], pos[adj[i]], lam, cfg) for i in range(n)])
        np.testing.assert_array_equal(own, np.stack([reference_input(maps[i], pos[i], pos[adj[i]], lam, cfg)
                                                     for i in range(n)]))
        np.testing.assert_array_equal(swarm_inputs(maps, pos, adj, lam, cfg), own)
        np.testing.assert_array_equal(swarm_inputs(maps, pos, adj, lam, cfg, cache), own)
    assert own[0, 1].max() > 0 and own[:, 2:4].any() and own.shape[1] == (6 if fine_map_px else 4)
    if fine_map_px:
        assert own[0, 5].max() > 0 and own[:, 4].any()       # the corner robot's fine crop reaches out of the world
    # A robot that stays reuses its channels until its maps take an observation.
    w, pixel = lam / lam.sum(), position_to_pixel(pos[3], 1.0, 512)
    kept = cache.channels(3, maps[3], w, pixel, cfg)
    assert cache.channels(3, maps[3], w, pixel, cfg) is kept
    maps[3].integrate(sense(fields, pixel, 64))
    assert cache.channels(3, maps[3], w, pixel, cfg) is not kept
    # Other maps with the same observation count and pixels (a new episode): nothing is reused.
    other = [ObservationMaps(2, 512, cfg.sensing.local_map_px // 2) for _ in range(n)]
    for i in range(n):
        for _ in range(maps[i].integrations):
            other[i].integrate(sense(fields[::-1].copy(), position_to_pixel(pos[i], 1.0, 512), 64))
    np.testing.assert_array_equal(swarm_inputs(other, pos, adj, lam, cfg, cache), swarm_inputs(other, pos, adj, lam, cfg))


def test_retain_freed_memory_applies_on_glibc():
    import platform
    assert retain_freed_memory() == (platform.libc_ver()[0] == "glibc")


def test_dihedral_augmentation_turns_maps_vectors_and_actions_together():
    offset, action = np.array([[40.0, -90.0]]), torch.tensor([[0.3, -0.8]])
    x = torch.zeros(6, 32, 32)
    x[0, 2, 25] = 1.0                                              # a blob east-ish, north row 2
    x[2:4] = torch.from_numpy(neighbour_channels(offset, 256.0, 32))
    x[4, 7, 30], x[5, 1, 3] = 2.0, 1.0                              # the fine crop's maps
    for k in range(8):
        xk, ak = dihedral(x, action, k)
        torch.testing.assert_close(dihedral(x[:4], action, k)[0], xk[:4])    # the paper's channels alone: the same
        torch.testing.assert_close(xk[4], dihedral(x[[4, 4, 2, 3]], action, k)[0][0])   # maps move as channel 0
        torch.testing.assert_close(xk[5], dihedral(x[[5, 5, 2, 3]], action, k)[0][0])
        m = np.eye(2)
        if k & 1:
            m = np.diag([-1.0, 1.0]) @ m
        if k & 2:
            m = np.diag([1.0, -1.0]) @ m
        if k & 4:
            m = np.array([[0.0, 1.0], [1.0, 0.0]]) @ m
        np.testing.assert_allclose(ak.numpy(), action.numpy() @ m.T, atol=1e-6)
        expect = neighbour_channels(offset @ m.T, 256.0, 32)
        # Same vector values, at the transformed pixel (up to the half-pixel grid offset).
        np.testing.assert_allclose(np.sort(xk[2:4].numpy().reshape(2, -1).sum(1)), np.sort(expect.reshape(2, -1).sum(1)),
                                   atol=1e-6)
        assert np.abs(np.argwhere(xk[2].numpy() != 0) - np.argwhere(expect[0] != 0)).max() <= 1
    # Mirroring twice is the identity.
    x2, a2 = dihedral(*dihedral(x, action, 3), 3)
    torch.testing.assert_close(x2, x)
    torch.testing.assert_close(a2, action)


@pytest.mark.skipif(not DEFAULT_MODEL.exists(), reason="shipped model not trained yet")
def test_shipped_model_loads():
    """It predates sensing.fine_map_px (not in its stored keys): it loads as built with the default, 0;
    a fine_map_px config refuses it, naming the key, unless asked to widen it."""
    policy = LpacPolicy.load(DEFAULT_MODEL, Config())
    assert "val_loss" in policy.meta
    assert "sensing.fine_map_px" not in torch.load(DEFAULT_MODEL, weights_only=True)["keys"]
    multiscale = Config().replace(**{"sensing.fine_map_px": 32})
    with pytest.raises(CheckpointError, match="sensing.fine_map_px: checkpoint 0 vs config 32"):
        LpacPolicy.load(DEFAULT_MODEL, multiscale)
    widened = LpacPolicy.load(DEFAULT_MODEL, multiscale, widen=True)
    assert widened.net.in_channels == 6 and widened.meta["widened_from_channels"] == 4


def test_a_key_missing_from_a_checkpoint_reads_as_its_default(tmp_path):
    cfg = Config()
    LpacPolicy.new(cfg).save(tmp_path / "m.pt")
    payload = torch.load(tmp_path / "m.pt", weights_only=True)
    del payload["keys"]["sensing.fine_map_px"]                   # as saved before the key existed
    torch.save(payload, tmp_path / "old.pt")
    LpacPolicy.load(tmp_path / "old.pt", cfg)
    with pytest.raises(CheckpointError, match="sensing.fine_map_px: checkpoint 0 vs config 64"):
        LpacPolicy.load(tmp_path / "old.pt", cfg.replace(**{"sensing.fine_map_px": 64}))


def randomised_policy(cfg, seed):
    """Random weights and BatchNorm statistics (a fresh network's are the identity)."""
    torch.manual_seed(seed)
    policy = LpacPolicy.new(cfg)
    with torch.no_grad():
        for bn in policy.net.perception.convs:
            if isinstance(bn, torch.nn.BatchNorm2d):
                bn.running_mean.normal_()
                bn.running_var.uniform_(0.2, 3.0)
        policy.net.action_std.fill_(0.3)
    return policy


def test_widened_network_acts_as_the_original_bit_for_bit(tmp_path):
    """widen_to: zero first-conv weights on the fine channels, everything else copied, so the actions
    equal the 4-channel network's, whatever the fine channels hold (batched, staged, delayed, training
    mode); saved, it loads for the fine_map_px config and its training moves the new weights."""
    cfg = Config().replace(**{"world.size_m": 512.0})
    multiscale = cfg.replace(**{"sensing.fine_map_px": 32})
    paper = randomised_policy(cfg, 7)
    wide = widen_to(paper, multiscale)
    w = wide.net.perception.convs[0].weight
    assert w.shape[1] == 6 and (w[:, 4:] == 0).all() and torch.equal(w[:, :4], paper.net.perception.convs[0].weight)
    rng = np.random.default_rng(8)
    x6 = rng.normal(size=(9, 6, 32, 32)).astype(np.float32) * 3.0          # fine channels far from zero
    x4, adj = x6[:, :4].copy(), random_graph(rng, 9, p=0.5)
    np.testing.assert_array_equal(wide.act_batched(x6, adj), paper.act_batched(x4, adj))
    np.testing.assert_array_equal(wide.act_staged(x6, adj), paper.act_staged(x4, adj))
    np.testing.assert_array_equal(wide.act_delayed(x6, adj)[0], paper.act_delayed(x4, adj)[0])
    wide.net.train(), paper.net.train()
    a = torch.from_numpy(adj)[None]
    out6 = wide.net(torch.from_numpy(x6)[None], a)
    assert torch.equal(out6, paper.net(torch.from_numpy(x4)[None], a))      # unfolded BatchNorm, batch statistics
    out6.square().mean().backward()
    assert w.grad[:, 4:].abs().sum() > 0                                    # training reaches the new channels
    wide.net.eval(), paper.net.eval()
    wide.save(tmp_path / "wide.pt")
    loaded = LpacPolicy.load(tmp_path / "wide.pt", multiscale)
    np.testing.assert_array_equal(loaded.act_batched(x6, adj), paper.act_batched(x4, adj))
    with pytest.raises(CheckpointError, match="sensing.fine_map_px: checkpoint 32 vs config 0"):
        LpacPolicy.load(tmp_path / "wide.pt", cfg)
    with pytest.raises(CheckpointError, match="nothing to widen"):
        widen_to(wide, multiscale)
    with pytest.raises(CheckpointError, match="model.gnn_hidden_dim: model 512 vs config 64"):
        widen_to(paper, multiscale.replace(**{"model.gnn_hidden_dim": 64}))


@pytest.mark.parametrize("n", [1, 7])
def test_staged_equals_batched_with_the_fine_channels(n):
    cfg = Config().replace(**{"sensing.fine_map_px": 32})
    net = randomised_policy(cfg, n).net
    rng = np.random.default_rng(n)
    x = torch.from_numpy(rng.normal(size=(n, 6, 32, 32)).astype(np.float32))
    adj = random_graph(rng, n)
    with torch.no_grad():
        torch.testing.assert_close(staged_forward(net, x, adj), net(x[None], torch.from_numpy(adj)[None])[0],
                                   atol=1e-5, rtol=1e-5)


def test_wider_messages_start_as_the_narrow_network(tmp_path):
    """widen_to with more perception features (the first GNN layer's messages): old weights copied, new
    head rows fresh, new first-filter columns zero, so the actions equal the narrow network's to float
    rounding (batched, robot by robot, delayed); training reaches the new weights through those columns,
    decentralized still equals batched, and a saved narrow checkpoint widens on load when asked."""
    cfg = Config().replace(**{"world.size_m": 512.0})
    wide_cfg = cfg.replace(**{"model.cnn_feature_dim": 64})
    narrow = randomised_policy(cfg, 3)
    wide = widen_to(narrow, wide_cfg)
    assert wide.meta["widened_from_features"] == 32 and "widened_from_channels" not in wide.meta
    head, old_head = wide.net.perception.head[1], narrow.net.perception.head[1]
    assert head.weight.shape == (64, old_head.weight.shape[1]) and torch.equal(head.weight[:32], old_head.weight)
    assert torch.equal(head.bias[:32], old_head.bias) and head.weight[32:].abs().sum() > 0
    for tap, old_tap in zip(wide.net.gnn[0].taps, narrow.net.gnn[0].taps):
        assert tap.weight.shape == (512, 64) and (tap.weight[:, 32:] == 0).all()
        assert torch.equal(tap.weight[:, :32], old_tap.weight)
    rng = np.random.default_rng(4)
    x, adj = rng.normal(size=(9, 4, 32, 32)).astype(np.float32), random_graph(rng, 9, p=0.5)
    for act in ("act_batched", "act_staged"):
        np.testing.assert_allclose(getattr(wide, act)(x, adj), getattr(narrow, act)(x, adj), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(wide.act_delayed(x, adj)[0], narrow.act_delayed(x, adj)[0], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(wide.act_staged(x, adj), wide.act_batched(x, adj), rtol=1e-5, atol=1e-5)
    delayed, sent = wide.act_delayed(x, adj)
    staged, staged_sent = wide.act_delayed_staged(x, adj)
    np.testing.assert_allclose(staged, delayed, rtol=1e-5, atol=1e-5)
    assert staged_sent[0][0].shape == (3, 64)           # what a robot sends for the first layer is 64 wide
    wide.net.train()
    wide.net(torch.from_numpy(x)[None], torch.from_numpy(adj)[None]).square().mean().backward()
    assert all(tap.weight.grad[:, 32:].abs().sum() > 0 for tap in wide.net.gnn[0].taps)
    wide.net.eval()
    narrow.save(tmp_path / "narrow.pt")
    with pytest.raises(CheckpointError, match="model.cnn_feature_dim: checkpoint 32 vs config 64.*warm-starts"):
        LpacPolicy.load(tmp_path / "narrow.pt", wide_cfg)
    loaded = LpacPolicy.load(tmp_path / "narrow.pt", wide_cfg, widen=True)
    np.testing.assert_allclose(loaded.act_batched(x, adj), narrow.act_batched(x, adj), rtol=1e-5, atol=1e-6)
    both = widen_to(narrow, wide_cfg.replace(**{"sensing.fine_map_px": 32}))
    assert both.meta["widened_from_channels"] == 4 and both.meta["widened_from_features"] == 32
    x6 = np.concatenate([x, rng.normal(size=(9, 2, 32, 32)).astype(np.float32)], axis=1)
    np.testing.assert_allclose(both.act_batched(x6, adj), narrow.act_batched(x, adj), rtol=1e-5, atol=1e-6)
    with pytest.raises(CheckpointError, match="model.cnn_feature_dim: model 64 vs config 32"):
        widen_to(wide, cfg)                             # narrowing is not widening


def test_loading_flushes_subnormal_weights(tmp_path):
    """Weight decay leaves weights below the float32 normal range; the CPU then runs the GNN's linear
    layers tens of times slower.  Loading sets them to zero (a change below 1.2e-38)."""
    from robot_node.lpac import flush_subnormal
    cfg = Config()
    policy = LpacPolicy.new(cfg)
    w = policy.net.gnn[1].taps[1].weight
    with torch.no_grad():
        w[0, :10] = 1e-40
        w[1, 0] = -3e-39
    policy.save(tmp_path / "m.pt")
    loaded = LpacPolicy.load(tmp_path / "m.pt", cfg).net.gnn[1].taps[1].weight
    assert (loaded[0, :10] == 0).all() and loaded[1, 0] == 0
    assert torch.equal(loaded[2:], w[2:])
    assert flush_subnormal(LpacPolicy.new(cfg).net) == 0


def test_eval_perception_folds_batchnorm_and_follows_weight_changes():
    """Eval inference folds each BatchNorm into its conv; it equals the unfolded layers, and the cache
    is rebuilt when a weight or running statistic changes in place or a state dict is loaded."""
    torch.manual_seed(3)
    cfg = Config()

    def randomised_net():
        net = LpacNet(cfg.model, cfg.sensing.cnn_map_px)
        with torch.no_grad():
            for bn in net.perception.convs:
                if isinstance(bn, torch.nn.BatchNorm2d):
                    bn.running_mean.normal_()
                    bn.running_var.uniform_(0.2, 3.0)
                    bn.weight.normal_()
                    bn.bias.normal_()
        return net.eval()

    net = randomised_net()
    x = torch.randn(5, 4, 32, 32)

    def folded_and_unfolded():
        with torch.no_grad():
            folded = net.perception(x)
        unfolded = net.perception(x).detach()          # grad enabled: the unfolded layers
        return folded, unfolded

    folded, unfolded = folded_and_unfolded()
    torch.testing.assert_close(folded, unfolded, atol=1e-5, rtol=1e-5)
    with torch.no_grad():
        net.perception.convs[1].running_var.mul_(4.0)
        net.perception.convs[0].weight.add_(0.1)
    changed, unfolded = folded_and_unfolded()
    assert (changed - folded).abs().max() > 1e-3
    torch.testing.assert_close(changed, unfolded, atol=1e-5, rtol=1e-5)
    net.train()
    net.perception(x * 2.0 + 1.0)                      # a training-mode forward moves the running statistics
    net.eval()
    moved, unfolded = folded_and_unfolded()
    assert (moved - changed).abs().max() > 1e-3
    torch.testing.assert_close(moved, unfolded, atol=1e-5, rtol=1e-5)
    net.load_state_dict(randomised_net().state_dict())
    loaded, unfolded = folded_and_unfolded()
    assert (loaded - changed).abs().max() > 1e-3
    torch.testing.assert_close(loaded, unfolded, atol=1e-5, rtol=1e-5)


def test_neighbour_sum_has_the_bits_of_the_float32_torch_sum_term_by_term():
    """sum_j y_j / sqrt(deg_i deg_j) from zero in the packets' order, as float32 torch computes it (the
    numpy form is what the robots run; the batched network is only equal to float rounding)."""
    rng = np.random.default_rng(11)
    for _ in range(3000):
        w, k = int(rng.choice([1, 2, 5, 32, 512])), int(rng.integers(0, 12))
        scale = 10.0 ** rng.uniform(-40, 38)
        received = [(torch.from_numpy((rng.standard_normal(w) * scale).astype(np.float32)), int(rng.integers(1, 200)))
                    for _ in range(k)]
        own = int(rng.integers(1, 200))
        like = torch.ones(w)
        reference = torch.zeros_like(like)
        for y, d in received:
            reference = reference + y / float(np.sqrt(own * d))
        got = neighbour_sum(like, own, received)
        assert got.dtype == torch.float32 and got.shape == like.shape
        assert np.array_equal(got.numpy().view(np.uint32), reference.numpy().view(np.uint32)), (w, k, own)
    with pytest.raises(RuntimeError):                    # inference only: no silent detach
        neighbour_sum(torch.ones(3), 1, [(torch.ones(3, requires_grad=True), 1)])
