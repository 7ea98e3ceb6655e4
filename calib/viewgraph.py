"""The view graph of the paper (sec. 3.2): cameras as nodes, shared wand samples as edges.

Edge weight ``1 / M_ij`` (M_ij = number of samples both cameras see whole); every camera's
pose is chained to the reference along its Dijkstra shortest path.
"""

from __future__ import annotations

import networkx as nx
import numpy as np

from wandcal.calib.camera import Pose
from wandcal.calib.observations import WandObservations, natural_key


def shared_counts(obs: WandObservations) -> np.ndarray:
    """(n_cams, n_cams) int: samples seen whole by both cameras (diagonal: by the camera)."""
    s = obs.seen().astype(np.int64)
    return s @ s.T


def build_view_graph(obs: WandObservations, min_shared: int = 8) -> nx.Graph:
    """Graph over all cameras; an edge where ``M_ij >= min_shared``, attributes ``n_shared``, ``weight``."""
    M = shared_counts(obs)
    G = nx.Graph()
    G.add_nodes_from(obs.camera_names)
    names = obs.camera_names
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            if M[i, j] >= min_shared:
                G.add_edge(names[i], names[j], n_shared=int(M[i, j]), weight=1.0 / M[i, j])
    return G


def graph_edges(G: nx.Graph) -> tuple:
    """``(a, b, n_shared)`` for every edge of ``G``, each pair's names and the pairs in natural order
    (:class:`wandcal.calib.paper.ViewGraphSummary` ``edges``)."""
    return tuple(sorted(((*sorted((a, b), key=natural_key), d["n_shared"]) for a, b, d in G.edges(data=True)),
                        key=lambda e: (natural_key(e[0]), natural_key(e[1]))))


def choose_component(G: nx.Graph, reference: str | None = None) -> set:
    """The connected component to calibrate.

    With a reference, its component; otherwise the one with most cameras (ties: most shared
    samples, then the natural order of the first name).
    """
    comps = [set(c) for c in nx.connected_components(G)]
    if reference is not None:
        return next(c for c in comps if reference in c)

    def key(c):
        total = sum(d["n_shared"] for _, _, d in G.subgraph(c).edges(data=True))
        return (-len(c), -total, natural_key(min(c, key=natural_key)))

    return min(comps, key=key)


def shortest_paths(G: nx.Graph, reference: str, nodes) -> dict:
    """Dijkstra path ``[camera, ..., reference]`` of every camera in ``nodes`` (weights 1/M_ij)."""
    paths = nx.single_source_dijkstra_path(G, reference, weight="weight")
    return {n: list(reversed(paths[n])) for n in nodes}


def chain_poses(paths: dict, edge_poses: dict) -> dict:
    """Chain pairwise poses along each path into ``camera_from_reference``.

    Parameters
    ----------
    paths : dict name -> [name, ..., reference]
    edge_poses : dict (a, b) -> Pose ``b_from_a`` (``X_b = R X_a + t``), one direction per edge.

    Returns
    -------
    dict name -> Pose ``name_from_reference``. Walking an edge against its stored direction uses
    the inverse ``(R^T, -R^T t)`` (METHOD.md, multi-camera unification).
    """
    out = {}
    for name, path in paths.items():
        pose = Pose.identity()  # reference_from_reference
        for near, far in zip(reversed(path[:-1]), reversed(path[1:])):
            # step from `far` (already expressed) to `near`: near_from_far
            if (far, near) in edge_poses:
                step = edge_poses[(far, near)]
            else:
                step = edge_poses[(near, far)].inverse()
            pose = pose.then(step)
        out[name] = pose
    return out


def well_supported_edges(G: nx.Graph, nodes, fraction: float = 0.5, max_per_camera: int | None = None) -> set:
    """Edges (sorted name pairs) with ``M_ij >= fraction * max_k M_ik`` for camera i or j.

    With ``max_per_camera``, each camera nominates at most that many of its qualifying edges
    (those with most shared samples), so that a large rig where every camera sees every sample
    does not calibrate all n (n - 1) / 2 pairs.
    """
    sub = G.subgraph(nodes)
    out = set()
    for n in nodes:
        mine = sorted(((d["n_shared"], m) for _, m, d in sub.edges(n, data=True)), key=lambda e: -e[0])
        if not mine:
            continue
        chosen = [m for k, m in mine if k >= fraction * mine[0][0]]
        for m in chosen[:max_per_camera]:
            out.add(tuple(sorted((n, m), key=natural_key)))
    return out


def average_focals(pair_focals: dict, G: nx.Graph, nodes, fraction: float = 0.5) -> dict:
    """Each camera's focal: mean over the pairs involving it with ``M_ij >= fraction * best M``.

    ``pair_focals`` maps (a, b) -> (f_a, f_b). The paper does not define "well supported";
    this is METHOD.md's reading. Falls back to all its pairs if none qualifies.
    """
    out = {}
    for n in nodes:
        mine = [(G.edges[a, b]["n_shared"], fa if a == n else fb) for (a, b), (fa, fb) in pair_focals.items()
                if n in (a, b)]
        if not mine:
            continue
        best = max(m for m, _ in mine)
        chosen = [f for m, f in mine if m >= fraction * best] or [f for _, f in mine]
        out[n] = float(np.mean(chosen))
    return out
