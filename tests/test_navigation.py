import math

import networkx as nx
import numpy as np
import pytest

from data_synth.navigation import OccupancyGrid, PathError


def test_blocked_cells_respect_clearance(scene, grid):
    assert grid.blocked.shape == (grid.nx, grid.ny)
    assert 0.2 < grid.blocked.mean() < 0.9
    # every free cell centre is at least `clearance` from walls
    free = np.argwhere(~grid.blocked)
    c = grid.center(free)
    assert np.all(c >= grid.clearance - 1e-9)
    assert np.all(c[:, 0] <= scene.size[0] - grid.clearance + 1e-9)


def test_astar_path_is_free_and_optimal(grid):
    rng = np.random.default_rng(0)
    G = nx.grid_2d_graph(grid.nx, grid.ny)
    G.add_edges_from(((i, j), (i + di, j + dj)) for i in range(grid.nx - 1) for j in range(grid.ny)
                     for di, dj in ((1, 1), (1, -1)) if 0 <= j + dj < grid.ny)
    for u, v in G.edges:
        G.edges[u, v]["w"] = math.dist(u, v)
    blocked = {tuple(c) for c in np.argwhere(grid.blocked)}
    corner = [(u, v) for u, v in G.edges if u[0] != v[0] and u[1] != v[1]
              and ((u[0], v[1]) in blocked or (v[0], u[1]) in blocked)]
    G.remove_edges_from(corner)
    G.remove_nodes_from(blocked)
    checked = 0
    for _ in range(10):
        a, b = grid.random_free_point(rng), grid.random_free_point(rng)
        sa, sb = grid.cell(a), grid.cell(b)
        if not nx.has_path(G, sa, sb):
            with pytest.raises(PathError, match="no walkable route"):
                grid.astar(a, b)
            continue
        raw = grid.astar(a, b, smooth=False)
        assert np.allclose(raw[0], a) and np.allclose(raw[-1], b)
        cells = [grid.cell(p) for p in raw[1:-1]]
        assert all(not grid.blocked[c] for c in cells)
        ours = sum(math.dist(grid.cell(p), grid.cell(q)) for p, q in zip(raw[:-1], raw[1:]))
        ref = nx.shortest_path_length(G, sa, sb, weight="w")
        assert abs(ours - ref) < 1e-6
        smooth = grid.astar(a, b)
        assert all(grid.line_free(p, q) for p, q in zip(smooth[:-1], smooth[1:]))
        checked += 1
    assert checked >= 5


def test_path_errors_name_the_problem(scene, grid):
    obj = scene.objects[0]
    free = grid.random_free_point(np.random.default_rng(1))
    with pytest.raises(PathError, match=f"start .*{obj.label} #{obj.id}"):
        grid.astar((obj.x, obj.y), free)
    with pytest.raises(PathError, match="goal .*outside the room"):
        grid.astar(free, (-1.0, 2.0))
    with pytest.raises(PathError, match="finite"):
        grid.astar(free, (np.nan, 1.0))
    with pytest.raises(ValueError, match="resolution"):
        OccupancyGrid(scene, resolution=0)


def test_random_free_points_reachable_from_a_start_are_reachable():
    """A cluttered room can fall apart into parts: with ``reachable_from`` every drawn goal has a route."""
    from data_synth.scene import generate_scene

    rng = np.random.default_rng(0)
    split = 0
    for sid in range(12):
        g = OccupancyGrid(generate_scene(sid, seed=0))
        start = g.random_free_point(rng)
        lengths, route_to = g.routes_from(start)
        split += int((~np.isfinite(lengths) & (g.dist >= g.clearance)).any())    # free cells out of reach
        for _ in range(5):
            goal = g.random_free_point(rng, reachable_from=start)
            assert np.isfinite(lengths[g.cell(goal)]) and len(route_to(goal)) >= 2
    assert split > 0, "no room had unreachable free cells: the test shows nothing"
    with pytest.raises(PathError, match="reachable_from"):
        g.random_free_point(rng, reachable_from=(-1.0, -1.0))
