"""Connectivity maintenance with control barrier functions and the delay heuristic (docs/method.md).

Every step each robot:
1. measures its neighbors by range and bearing and shares that row through
   virtual stigmergy (key = its id);
2. builds the swarm's distance matrix from the rows it has received (fresher
   view of a pair wins; its own row is always fresh, see
   swarmrt.control.shared_distances);
3. inflates the distances by the delay heuristic, delta = d + 2 u_max (tau + kappa);
4. computes lambda2 and v2 from that matrix and its own gradient of lambda2;
5. solves its CBF QP (connectivity, collisions, speed) around the desired
   velocity and commands the result. Where the exact CBF is infeasible (lambda2 below
   epsilon and out of reach within the speed limit), it commands the least-violating
   velocity instead: lambda2 climbs as fast as the limits allow, collisions stay hard
   (swarmrt.control.cbf, regimes exact / relaxed / squeezed / stopped).

Params (defaults in brackets): epsilon [0.1], R [1.0], d_min [0.25], u_max [0.2],
gamma [5.0], behavior ["disconnect" | "coverage" | "none"], k [0.05] (disconnecting
gain, m/s), N [robots known] (swarm size for the disconnecting directions),
coverage: sensing_radius (m), arena ([w, h], the arena [0, w] x [0, h]), gain [1.0] (1/s):
Lloyd's step toward the centroid of the robot's Voronoi cell, clipped to the arena and
its sensing disk, among the neighbors it hears (placed by range and bearing) and the
robots it does not hear but whose positions stigmergy brings (each robot shares its
own position in stigmergy POSITIONS while covering),
heuristic ["constant" | "off" | "age"], tau [0.0] (s, constant mode), kappa [0.04].
Beyond the paper: eigen_gap [0.0] > 0 also constrains every eigenvalue within eigen_gap
of lambda2 (up to 3), so a near-repeated lambda2 cannot slide down unseen; split
["even" | "gradient"]: the global constraint split 1/N (the paper), or in proportion to
each robot's bound on its gradient's norm, so robots that can do little are asked little.
fallback ["relax" | "stop"]: what an infeasible exact QP gives, the least-violating command
or (the paper) zero velocity. alpha ["saturated" | "identity"]: below epsilon, ask lambda2 to
rise only as fast as this robot's speed limit lets it (the connectivity bound capped at what the
speed polygon can give along the gradient), or at the rate epsilon - lambda2 whatever it can do
(the paper; swarmrt.control.cbf). neighbor_hold [0.25] (s): a neighbour not heard in this step
still counts if heard that recently (measure_neighbors); 0 uses only this step's packets.
collision_margin [0.05] (m): the collision rows hold neighbours d_min + margin apart; inside that band
they push back only as far as lambda2 can spare it (never against the connectivity row), and push
out hard only from inside d_min (swarmrt.control.cbf); 0 is docs/method.md's row. The default is the
differential drive's projection distance l: the QP steers the point l ahead of the axle while the
distances are the bodies' centres, and a robot that turns swings its centre around that point
(docs/connectivity.md, "A margin of the projection distance"). Add about 2 sigma of range noise.
A held neighbour's collision row takes it u_max x its age closer (stricter, never a push-out on that guess alone).
Heuristic "constant" inflates every distance with the same tau, as in the paper;
"age" uses each pair's own age (0 for this robot's own measurements) instead.
Needs positioning (robot.pose): the QP works in the world frame.

Logged every step (numbers): lambda2_estimate, qp_regime (swarmrt.control.cbf.Regime: 0 exact,
1 relaxed, 2 squeezed, 3 stopped), qp_saturated (1 when the connectivity bound was capped), qp_collision_limited (1 when it
was capped further, at what the collision rows allow), qp_violation (m/s the command misses the connectivity rows
by), connectivity_active, and the distance rows it holds: known_keys, mean_age (s).
"""

import math

import numpy as np

from swarmrt.control.cbf import ALPHAS, FALLBACKS, ConnectivityQP
from swarmrt.control.connectivity import edge_weights, eigen_cluster, gradient_norm_bounds, inflate, lambda2_gradient
from swarmrt.control.coverage import arena_polygon, lloyd_velocity, voronoi_cell
from swarmrt.control.shared_distances import encode_row, merge_views

ROWS = 1  # stigmergy id of the shared distance rows
POSITIONS = 2  # stigmergy id of the robots' own positions (coverage only)
HEURISTICS = ("off", "constant", "age")
SPLITS = ("even", "gradient")
BEHAVIORS = ("disconnect", "coverage", "none")

settings = {}
qp = None
heard = {}  # neighbour id -> (its world position when last heard, that time, measured distance)


def init(robot):
    global qp
    p = robot.params
    settings.update(
        epsilon=p.get("epsilon", 0.1),
        R=p.get("R", 1.0),
        d_min=p.get("d_min", 0.25),
        u_max=p.get("u_max", 0.2),
        gamma=p.get("gamma", 5.0),
        behavior=p.get("behavior", "disconnect"),
        k=p.get("k", 0.05),
        N=p.get("N"),
        heuristic=p.get("heuristic", "constant"),
        tau=p.get("tau", 0.0),
        kappa=p.get("kappa", 0.04),
        gain=p.get("gain", 1.0),
        eigen_gap=p.get("eigen_gap", 0.0),
        split=p.get("split", "even"),
        fallback=p.get("fallback", "relax"),
        alpha=p.get("alpha", "saturated"),
        neighbor_hold=p.get("neighbor_hold", 0.25),
        collision_margin=p.get("collision_margin", 0.05),
    )
    if settings["heuristic"] not in HEURISTICS:
        raise ValueError(f"params.heuristic must be one of {HEURISTICS}, got {settings['heuristic']!r}")
    if settings["behavior"] not in BEHAVIORS:
        raise ValueError(f"params.behavior must be one of {BEHAVIORS}, got {settings['behavior']!r}")
    if settings["split"] not in SPLITS:
        raise ValueError(f"params.split must be one of {SPLITS}, got {settings['split']!r}")
    if settings["fallback"] not in FALLBACKS:
        raise ValueError(f"params.fallback must be one of {FALLBACKS}, got {settings['fallback']!r}")
    if settings["alpha"] not in ALPHAS:
        raise ValueError(f"params.alpha must be one of {ALPHAS}, got {settings['alpha']!r}")
    if settings["behavior"] == "coverage":
        if "sensing_radius" not in p or "arena" not in p:
            raise ValueError('behavior = "coverage" needs params.sensing_radius (m) and params.arena = [w, h]')
        settings.update(sensing_radius=p["sensing_radius"], arena=arena_polygon(*p["arena"]))
    qp = ConnectivityQP(
        settings["N"] or 1,
        gamma=settings["gamma"],
        d_min=settings["d_min"],
        u_max=settings["u_max"],
        epsilon=settings["epsilon"],
        fallback=settings["fallback"],
        alpha=settings["alpha"],
        margin=settings["collision_margin"],
    )


def known_positions(robot, own, rel, heard):
    """World positions of the robots this one knows of: those it hears, placed by range and bearing,
    then the others from the positions they shared (a robot out of radio range can still cut the cell)."""
    positions = robot.stigmergy(POSITIONS)
    positions.put(robot.id, (round(float(own[0]), 3), round(float(own[1]), 3)))
    shared = [positions.entry(key).value for key in positions.keys() if key != robot.id and key not in heard]
    return np.vstack([own - rel, np.array(shared, dtype=float).reshape(-1, 2)])


def desired_velocity(robot, swarm_size, own, rel, heard):
    behavior = settings["behavior"]
    if behavior == "none":
        return np.zeros(2)
    if behavior == "coverage":
        others = known_positions(robot, own, rel, heard)
        cell = voronoi_cell(own, others, settings["arena"], settings["sensing_radius"])
        return lloyd_velocity(own, cell, settings["gain"], settings["u_max"])
    angle = 2 * math.pi * (robot.id + 1) / (swarm_size + 1)
    return settings["k"] * np.array([math.cos(angle), math.sin(angle)])


def measure_neighbors(robot, own, heading):
    """Ids, distances, x_i - x_j (world frame) and position ages (s) of the neighbours heard now, and of
    those heard within params.neighbor_hold seconds: with jitter, loss or robots on their own clock
    phases a neighbour's packet does not arrive in every step, and a row without it would unlink the
    pair. A held neighbour is placed where it was heard; it may have moved u_max per second since, so
    its distance is taken that much longer (the delay heuristic's worst case for one robot), and its
    collision row that much shorter (swarmrt.control.cbf, `advance`)."""
    now = robot.time
    for n in robot.neighbors:
        bearing = heading + n.azimuth
        heard[n.id] = (own + n.distance * np.array([math.cos(bearing), math.sin(bearing)]), now, n.distance)
    ids, distances, rel, ages = [], [], [], []
    for robot_id, (position, when, distance) in sorted(heard.items(), key=lambda item: item[1][1] != now):
        if when == now:
            ids.append(robot_id), distances.append(distance), rel.append(own - position), ages.append(0.0)
        elif now - when <= settings["neighbor_hold"]:
            offset = own - position
            held = float(np.hypot(*offset)) + settings["u_max"] * (now - when)
            if held <= settings["R"]:
                ids.append(robot_id), distances.append(held), rel.append(offset), ages.append(now - when)
    return (np.array(ids, dtype=np.int64), np.array(distances), np.array(rel, dtype=float).reshape(-1, 2),
            np.array(ages))


def step(robot):
    if robot.pose is None:
        if not settings.get("had_pose"):
            raise RuntimeError("connectivity.py needs positioning (world.positioning = true)")
        # Motion capture lost this robot: hold still until it is tracked again (without a pose there
        # is no world frame, so stop its wheels).
        robot.set_wheels(0.0, 0.0)
        robot.log("without_pose", 1)
        return
    settings["had_pose"] = True
    x, y, heading = robot.pose
    neighbor_ids, measured, rel, ages_heard = measure_neighbors(robot, np.array([x, y]), heading)

    rows = robot.stigmergy(ROWS)
    rows.put(robot.id, encode_row(neighbor_ids, measured))
    shared = {}
    for key in rows.keys():
        entry = rows.entry(key)
        # Clocks that drift apart can make a fresh entry's age a hair negative: it is fresh.
        shared[key] = (entry.value, max(entry.age, 0.0))
    ids, distances, ages = merge_views(robot.id, neighbor_ids, measured, shared)

    heuristic, u_max, kappa = settings["heuristic"], settings["u_max"], settings["kappa"]
    if heuristic == "constant":
        distances = inflate(distances, u_max, settings["tau"], kappa)
    elif heuristic == "age":
        distances = inflate(distances, u_max, ages, kappa)
    np.fill_diagonal(distances, 0.0)

    R = settings["R"]
    lambdas, vectors = eigen_cluster(edge_weights(distances, R), settings["eigen_gap"])
    me = int(np.searchsorted(ids, robot.id))
    others = np.searchsorted(ids, neighbor_ids)
    gradients = np.array([lambda2_gradient(rel, distances[me, others], v[me], v[others], R) for v in vectors.T])
    share = 1.0 / len(ids)
    if settings["split"] == "gradient":
        bounds = gradient_norm_bounds(distances, vectors[:, 0], R)
        if bounds.sum() > 0:
            share = bounds[me] / bounds.sum()

    swarm_size = settings["N"] or len(ids)
    u_des = desired_velocity(robot, swarm_size, np.array([x, y]), rel, set(neighbor_ids.tolist()))
    result = qp.solve(u_des, lambdas, None, gradients, rel, share=share, advance=u_max * ages_heard)
    robot.set_velocity(float(result.u[0]), float(result.u[1]))
    robot.log("lambda2_estimate", float(lambdas[0]))
    robot.log("qp_regime", int(result.regime))
    robot.log("qp_saturated", int(result.saturated))
    robot.log("qp_collision_limited", int(result.collision_limited))
    robot.log("qp_violation", result.violation)
    robot.log("connectivity_active", result.connectivity_active)
    robot.log("known_keys", len(shared))
    robot.log("mean_age", sum(age for _row, age in shared.values()) / len(shared))
