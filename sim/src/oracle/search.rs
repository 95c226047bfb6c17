//! One UAV's search over its whole action sequence: a beam search through time, with the
//! obstacles and the committed UAVs as hard constraints, the UAVs not yet planned (assumed to
//! fly straight) as a soft cost, and the reward terms of Eq. 1 as the objective.
//!
//! Each step expands every node of the beam by every action, drops the children that collide,
//! and keeps the best child per cell of (lateral offset, heading, lag behind the slot), so the
//! beam spans every way around an obstacle instead of crowding on the lane until the obstacle
//! arrives; a global cap bounds the beam. Children are ranked by the reward so far plus a rough
//! estimate of what returning to the lane will cost.

use std::f64::consts::FRAC_1_SQRT_2;

use nalgebra::Vector2;

use super::model::{Index, Track, World};

/// How the search is shaped (from the oracle's configuration).
#[derive(Debug, Clone)]
pub(super) struct SearchParams {
    /// The actions tried at each step.
    pub(super) actions: Vec<f32>,
    /// The most nodes kept per step.
    pub(super) beam_width: usize,
    /// Width of a lateral cell, metres.
    pub(super) lateral_bin: f64,
    /// Width of a heading cell, radians.
    pub(super) heading_bin: f64,
    /// Nodes farther than this from their lane are dropped, metres.
    pub(super) max_lateral: f64,
    /// Reward given up per step spent in contact with a UAV not yet planned.
    pub(super) soft_penalty: f64,
}

/// What another UAV is to the one being planned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Role {
    /// Not flying (removed): ignored.
    Absent,
    /// Not planned yet; assumed to fly straight; contact costs `soft_penalty` per step.
    Pending,
    /// Planned before: its track is fixed and contact is forbidden.
    Committed,
}

/// The other UAVs: their current tracks, their roles and the index of their positions.
#[derive(Debug, Clone, Copy)]
pub(super) struct Others<'a> {
    pub(super) tracks: &'a [Option<Track>],
    pub(super) roles: &'a [Role],
    pub(super) index: &'a Index,
}

/// Safety margins added to the safeguard distances, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Margins {
    pub(super) obstacle: f64,
    pub(super) uav: f64,
}

/// A search's answer.
#[derive(Debug, Clone)]
pub(super) struct Found {
    /// The track chosen: collision-free when `feasible`, else the one that lasts longest.
    pub(super) track: Track,
    /// Whether the track avoids every obstacle and every committed UAV.
    pub(super) feasible: bool,
}

#[derive(Debug, Clone, Copy)]
struct Node {
    pos: Vector2<f64>,
    heading: f64,
    g: f64,
    soft: u32,
    parent: u32,
    action: u8,
}

#[derive(Debug, Clone, Copy)]
struct Child {
    node: Node,
    cell: (i32, i16, u8),
    score: f64,
}

/// Contacts of UAV `i` flying `p0 -> p1` into step `s`: `None` when it touches a committed
/// UAV, else the number of pending UAVs it touches.
fn contacts(
    world: &World,
    others: Others<'_>,
    i: usize,
    (p0, p1): (Vector2<f64>, Vector2<f64>),
    s: usize,
    margin: f64,
) -> Option<u32> {
    let swept_reach = if world.swept {
        2.0 * world.step_len()
    } else {
        0.0
    };
    let reach = world.d_v2v + margin + swept_reach;
    let mut soft = 0;
    for j in others.index.near(s, p1.x, reach) {
        let role = others.roles[j];
        if j == i || role == Role::Absent {
            continue;
        }
        let Some(t) = &others.tracks[j] else { continue };
        if world.uavs_touch(p0, p1, t.pos[s - 1], t.pos[s], margin) {
            if role == Role::Committed {
                return None;
            }
            soft += 1;
        }
    }
    Some(soft)
}

/// The first step at which UAV `i` flying `track` comes too close to an obstacle or a
/// committed UAV, if it does.
pub(super) fn first_conflict(
    world: &World,
    others: Others<'_>,
    i: usize,
    track: &Track,
    m: Margins,
) -> Option<usize> {
    (1..track.pos.len()).find(|&s| {
        let seg = (track.pos[s - 1], track.pos[s]);
        world.hits_obstacle(seg.0, seg.1, s, m.obstacle)
            || contacts(world, others, i, seg, s, m.uav).is_none()
    })
}

/// A rough value of what is left after step `s` at `node`: the lag behind the slot stays for
/// good (the slot moves at the UAV's own speed), the lateral offset shrinks on a 45 deg return
/// that adds lag and gives up heading reward, and turning back to the lane's heading costs
/// its yaw.
fn to_go(world: &World, i: usize, node: &Node, s: usize) -> f64 {
    let remaining = world.horizon.saturating_sub(s) as f64;
    let dy = (node.pos.y - world.start[i].y).abs();
    let back = world.step_len() * FRAC_1_SQRT_2;
    let t_ret = (dy / back).min(remaining);
    let lag = if world.lateral_only() {
        0.0
    } else {
        (world.slot(i, s).x - node.pos.x).abs() + t_ret * (world.step_len() - back)
    };
    -(remaining * lag + 0.5 * t_ret * dy) / world.d_max
        - t_ret * (1.0 - FRAC_1_SQRT_2)
        - node.heading.abs() / world.yaw_max()
}

/// The cell of a node: lateral offset, heading and lag behind the slot (in classes of
/// doubling width).
fn cell(world: &World, p: &SearchParams, i: usize, node: &Node, s: usize) -> (i32, i16, u8) {
    let dy = node.pos.y - world.start[i].y;
    let lat = (dy / p.lateral_bin).floor() as i32;
    let bins = (std::f64::consts::TAU / p.heading_bin).round().max(1.0) as i64;
    let head = ((node.heading / p.heading_bin).round() as i64).rem_euclid(bins) as i16;
    let lag = world.slot(i, s).x - node.pos.x;
    let lag_class = [2.0, 6.0, 14.0, 30.0]
        .iter()
        .take_while(|&&edge| lag >= edge)
        .count() as u8;
    (lat, head, lag_class)
}

/// The best child per cell, then the best `beam_width` of those.
fn prune(children: &mut [Child], p: &SearchParams) -> Vec<Node> {
    let order = |a: &Child, b: &Child| {
        a.cell
            .cmp(&b.cell)
            .then(b.score.total_cmp(&a.score))
            .then(a.node.parent.cmp(&b.node.parent))
            .then(a.node.action.cmp(&b.node.action))
    };
    children.sort_unstable_by(order);
    let mut kept: Vec<Child> = Vec::with_capacity(children.len().min(p.beam_width * 2));
    for c in children.iter() {
        if kept.last().is_none_or(|k| k.cell != c.cell) {
            kept.push(*c);
        }
    }
    if kept.len() > p.beam_width {
        let by_score = |a: &Child, b: &Child| b.score.total_cmp(&a.score).then(a.cell.cmp(&b.cell));
        kept.select_nth_unstable_by(p.beam_width.saturating_sub(1), by_score);
        kept.truncate(p.beam_width);
    }
    kept.into_iter().map(|c| c.node).collect()
}

/// The actions from the root to node `k` of layer `layers.len() - 1`.
fn actions_to(layers: &[Vec<Node>], mut k: usize, p: &SearchParams) -> Vec<f32> {
    let mut actions = Vec::with_capacity(layers.len());
    for layer in layers.iter().skip(1).rev() {
        let n = layer[k];
        actions.push(p.actions.get(usize::from(n.action)).copied().unwrap_or(0.0));
        k = n.parent as usize;
    }
    actions.reverse();
    actions
}

/// The index of the best node of `layer` by reward less the soft cost.
fn best(layer: &[Node], soft_penalty: f64) -> usize {
    let value = |n: &Node| n.g - soft_penalty * f64::from(n.soft);
    layer
        .iter()
        .enumerate()
        .max_by(|a, b| value(a.1).total_cmp(&value(b.1)).then(b.0.cmp(&a.0)))
        .map_or(0, |(k, _)| k)
}

/// Searches UAV `i`'s whole action sequence against `others`.
pub(super) fn beam(
    world: &World,
    p: &SearchParams,
    i: usize,
    others: Others<'_>,
    m: Margins,
) -> Found {
    let root = Node {
        pos: world.init_pos[i],
        heading: world.init_heading[i],
        g: 0.0,
        soft: 0,
        parent: 0,
        action: 0,
    };
    let mut layers = vec![vec![root]];
    let mut children: Vec<Child> = Vec::new();
    for s in 0..world.horizon {
        children.clear();
        for (k, n) in layers[s].iter().enumerate() {
            for (ai, &a) in p.actions.iter().enumerate() {
                let (pos, heading) = world.advance(n.pos, n.heading, a);
                if (pos.y - world.start[i].y).abs() > p.max_lateral
                    || world.hits_obstacle(n.pos, pos, s + 1, m.obstacle)
                {
                    continue;
                }
                let Some(soft) = contacts(world, others, i, (n.pos, pos), s + 1, m.uav) else {
                    continue;
                };
                let node = Node {
                    pos,
                    heading,
                    g: n.g + world.reward(i, pos, heading, a, s + 1),
                    soft: n.soft + soft,
                    parent: k as u32,
                    action: ai as u8,
                };
                let score =
                    node.g - p.soft_penalty * f64::from(node.soft) + to_go(world, i, &node, s + 1);
                children.push(Child {
                    node,
                    cell: cell(world, p, i, &node, s + 1),
                    score,
                });
            }
        }
        if children.is_empty() {
            break;
        }
        layers.push(prune(&mut children, p));
    }
    let feasible = layers.len() == world.horizon + 1;
    let last = layers.last().map_or(&[][..], |l| &l[..]);
    let actions = actions_to(&layers, best(last, p.soft_penalty), p);
    Found {
        track: world.fly(i, &actions),
        feasible,
    }
}
