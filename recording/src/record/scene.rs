//! The `/formation/scene` message (`foxglove.SceneUpdate`) and the `/tf` message
//! (`foxglove.FrameTransforms`) of one logged tick.
//!
//! The scene has four entities: `agents` (one sphere per agent in the world frame, coloured by
//! status, the leader circled, labels), `links` (the interaction tree), and, in the moving
//! `formation` frame, `target` (the reference polygon, at the reference's scale) and
//! `mirrors` (the `n` mirror lines of C_nv). Every field Foxglove's schema requires is
//! written, with empty arrays where unused. Sphere `i`'s position is exactly `p_i`.

use std::f64::consts::PI;

use formation::{Polygon, ReferenceState};
use scenario::Setup;
use serde::Serialize;

use super::messages::StepStatus;

/// The world frame (positions, as the plant has them).
pub const WORLD_FRAME: &str = "world";
/// The moving frame of the maneuver reference (the world frame itself for static laws).
pub const FORMATION_FRAME: &str = "formation";

/// Simulated time in integer nanoseconds (a recording's `log_time`).
pub fn time_ns(t: f64) -> u64 {
    if t.is_finite() && t > 0.0 {
        (t * 1e9).round() as u64
    } else {
        0
    }
}

/// A Foxglove `time` (or `duration`).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Time {
    pub sec: u64,
    pub nsec: u64,
}

/// The Foxglove `time` of `t` seconds.
pub fn stamp(t: f64) -> Time {
    let ns = time_ns(t);
    Time {
        sec: ns / 1_000_000_000,
        nsec: ns % 1_000_000_000,
    }
}

#[derive(Debug, Clone, Copy, Serialize)]
struct Vector3 {
    x: f64,
    y: f64,
    z: f64,
}

fn point(x: f64, y: f64) -> Vector3 {
    Vector3 { x, y, z: 0.0 }
}

#[derive(Debug, Clone, Copy, Serialize)]
struct Quaternion {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

const IDENTITY: Quaternion = Quaternion {
    x: 0.0,
    y: 0.0,
    z: 0.0,
    w: 1.0,
};

#[derive(Debug, Clone, Copy, Serialize)]
struct Pose {
    position: Vector3,
    orientation: Quaternion,
}

fn pose(x: f64, y: f64, z: f64) -> Pose {
    Pose {
        position: Vector3 { x, y, z },
        orientation: IDENTITY,
    }
}

#[derive(Debug, Clone, Copy, Serialize)]
struct Color {
    r: f64,
    g: f64,
    b: f64,
    a: f64,
}

const fn colour(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

fn status_colour(status: Option<StepStatus>) -> Color {
    match status {
        Some(StepStatus::Used) | None => colour(0.20, 0.55, 1.0, 1.0),
        Some(StepStatus::HeldLate | StepStatus::HeldRejected) => colour(1.0, 0.60, 0.10, 1.0),
        Some(StepStatus::HeldDown | StepStatus::HeldConnecting) => colour(0.90, 0.15, 0.15, 1.0),
    }
}

#[derive(Debug, Clone, Serialize)]
struct Sphere {
    pose: Pose,
    size: Vector3,
    color: Color,
}

#[derive(Debug, Clone, Serialize)]
struct Text {
    pose: Pose,
    billboard: bool,
    font_size: f64,
    scale_invariant: bool,
    color: Color,
    text: String,
}

#[derive(Debug, Clone, Serialize)]
struct Line {
    #[serde(rename = "type")]
    kind: u32,
    pose: Pose,
    thickness: f64,
    scale_invariant: bool,
    points: Vec<Vector3>,
    color: Color,
    colors: [Color; 0],
    indices: [u32; 0],
}

const LINE_LOOP: u32 = 1;
const LINE_LIST: u32 = 2;

fn line(kind: u32, points: Vec<Vector3>, thickness: f64, color: Color) -> Line {
    Line {
        kind,
        pose: pose(0.0, 0.0, 0.0),
        thickness,
        scale_invariant: true,
        points,
        color,
        colors: [],
        indices: [],
    }
}

/// An entity with every field Foxglove requires (empty arrays where unused).
#[derive(Debug, Serialize)]
struct Entity<'a> {
    timestamp: Time,
    frame_id: &'static str,
    id: &'static str,
    lifetime: Time,
    frame_locked: bool,
    metadata: [(); 0],
    arrows: [(); 0],
    cubes: [(); 0],
    spheres: &'a [Sphere],
    cylinders: [(); 0],
    lines: &'a [Line],
    triangles: [(); 0],
    texts: &'a [Text],
    models: [(); 0],
}

impl<'a> Entity<'a> {
    fn new(t: f64, frame_id: &'static str, id: &'static str) -> Self {
        Self {
            timestamp: stamp(t),
            frame_id,
            id,
            lifetime: Time { sec: 0, nsec: 0 },
            frame_locked: frame_id != WORLD_FRAME,
            metadata: [],
            arrows: [],
            cubes: [],
            spheres: &[],
            cylinders: [],
            lines: &[],
            triangles: [],
            texts: &[],
            models: [],
        }
    }
}

/// A `foxglove.SceneUpdate`.
#[derive(Debug, Serialize)]
pub struct SceneUpdate<'a> {
    deletions: [(); 0],
    entities: [Entity<'a>; 4],
}

/// What the scene needs of the run, and the scratch its updates are built in.
#[derive(Debug, Clone)]
pub struct SceneSpec {
    n: usize,
    polygon: Polygon,
    leader: Option<usize>,
    links: Vec<(usize, usize)>,
    /// Sphere diameter, world units.
    size: f64,
    spheres: Vec<Sphere>,
    texts: Vec<Text>,
    /// links, target, mirrors.
    lines: [Vec<Line>; 3],
}

impl SceneSpec {
    pub fn new(setup: &Setup) -> Self {
        let f = &setup.formation;
        let spread = setup
            .initial
            .iter()
            .map(|p| p.norm())
            .filter(|r| r.is_finite())
            .fold(1.0f64, f64::max);
        Self {
            n: f.n(),
            polygon: *f.polygon(),
            leader: f.law().is_anchored().then_some(f.leader()),
            links: f.tree().edges().iter().map(|e| (e.i, e.j)).collect(),
            size: (0.06 * spread).clamp(0.02, 1.0),
            spheres: Vec::with_capacity(f.n() + 1),
            texts: Vec::with_capacity(f.n()),
            lines: [Vec::new(), Vec::new(), Vec::new()],
        }
    }

    /// The scene at time `t`: positions `xy` (`x_1, y_1, ...`), each agent's status (`None`:
    /// not known), the reference's scale `s`.
    pub fn update(
        &mut self,
        t: f64,
        xy: &[f64],
        status: &[Option<StepStatus>],
        s: f64,
    ) -> SceneUpdate<'_> {
        let at = |i: usize| (xy.get(2 * i).copied(), xy.get(2 * i + 1).copied());
        self.spheres.clear();
        self.texts.clear();
        let d = self.size;
        for i in 0..self.n {
            let (Some(x), Some(y)) = at(i) else { break };
            let st = status.get(i).copied().flatten();
            self.spheres.push(Sphere {
                pose: pose(x, y, 0.0),
                size: Vector3 { x: d, y: d, z: d },
                color: status_colour(st),
            });
            let mut text = (i + 1).to_string();
            if self.leader == Some(i) {
                text.push_str(" leader");
            }
            if let Some(st) = st.filter(|s| s.held()) {
                text.push(' ');
                text.push_str(st.name());
            }
            self.texts.push(Text {
                pose: pose(x, y, 1.5 * d),
                billboard: true,
                font_size: 14.0,
                scale_invariant: true,
                color: colour(1.0, 1.0, 1.0, 1.0),
                text,
            });
        }
        // The leader: a translucent gold halo around its sphere (after the agents, so that
        // sphere i stays agent i).
        if let Some((Some(x), Some(y))) = self.leader.map(at) {
            let d = 2.2 * self.size;
            self.spheres.push(Sphere {
                pose: pose(x, y, 0.0),
                size: Vector3 {
                    x: d,
                    y: d,
                    z: 0.2 * d,
                },
                color: colour(1.0, 0.84, 0.0, 0.35),
            });
        }
        let links = self
            .links
            .iter()
            .filter_map(|&(i, j)| match (at(i), at(j)) {
                ((Some(xi), Some(yi)), (Some(xj), Some(yj))) => {
                    Some([point(xi, yi), point(xj, yj)])
                }
                _ => None,
            })
            .flatten()
            .collect();
        let s = if s.is_finite() { s } else { 1.0 };
        let target = (0..self.n)
            .map(|i| {
                let v = self.polygon.vertex(i) * s;
                point(v.x, v.y)
            })
            .collect();
        let o = self.polygon.orientation.sign();
        let half = 1.3 * s;
        let mirrors = (0..self.n)
            .flat_map(|k| {
                let a = self.polygon.phi0 + o * PI * k as f64 / self.n as f64;
                let (sin, cos) = a.sin_cos();
                [
                    point(-half * cos, -half * sin),
                    point(half * cos, half * sin),
                ]
            })
            .collect();
        self.lines = [
            vec![line(LINE_LIST, links, 2.0, colour(0.7, 0.7, 0.7, 1.0))],
            vec![line(LINE_LOOP, target, 1.5, colour(0.3, 0.9, 0.4, 0.8))],
            vec![line(LINE_LIST, mirrors, 1.0, colour(0.6, 0.6, 0.9, 0.6))],
        ];
        let [links, target, mirrors] = &self.lines;
        SceneUpdate {
            deletions: [],
            entities: [
                Entity {
                    spheres: &self.spheres,
                    texts: &self.texts,
                    ..Entity::new(t, WORLD_FRAME, "agents")
                },
                Entity {
                    lines: links,
                    ..Entity::new(t, WORLD_FRAME, "links")
                },
                Entity {
                    lines: target,
                    ..Entity::new(t, FORMATION_FRAME, "target")
                },
                Entity {
                    lines: mirrors,
                    ..Entity::new(t, FORMATION_FRAME, "mirrors")
                },
            ],
        }
    }
}

#[derive(Debug, Serialize)]
struct FrameTransform {
    timestamp: Time,
    parent_frame_id: &'static str,
    child_frame_id: &'static str,
    translation: Vector3,
    rotation: Quaternion,
}

/// A `foxglove.FrameTransforms`.
#[derive(Debug, Serialize)]
pub struct FrameTransforms {
    transforms: [FrameTransform; 1],
}

/// `world -> formation` at time `t`: the maneuver reference's `r(t)` and `theta(t)` (its scale,
/// which a transform cannot carry, is drawn into the target), identity for static laws.
pub fn frame_transforms(t: f64, chi: Option<&ReferenceState>) -> FrameTransforms {
    let (x, y, theta) = chi.map_or((0.0, 0.0, 0.0), |c| (c.r.x, c.r.y, c.theta));
    let (sin, cos) = (theta / 2.0).sin_cos();
    FrameTransforms {
        transforms: [FrameTransform {
            timestamp: stamp(t),
            parent_frame_id: WORLD_FRAME,
            child_frame_id: FORMATION_FRAME,
            translation: point(x, y),
            rotation: Quaternion {
                x: 0.0,
                y: 0.0,
                z: sin,
                w: cos,
            },
        }],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sphere_i_is_agent_i_at_its_exact_position() {
        let setup = scenario::Scenario::from_toml("n = 4\nlaw = \"augmented\"\n")
            .unwrap()
            .build()
            .unwrap();
        let mut spec = SceneSpec::new(&setup);
        let xy = [0.1 + 0.2, 1.0, -2.0, 3.0, 4.0, 5.0, 6.0, 7.0];
        let status = [
            Some(StepStatus::Used),
            Some(StepStatus::HeldDown),
            None,
            None,
        ];
        let scene = serde_json::to_value(spec.update(0.5, &xy, &status, 1.0)).unwrap();
        let spheres = scene["entities"][0]["spheres"].as_array().unwrap();
        assert_eq!(spheres.len(), 4 + 1, "four agents and the leader's halo");
        assert_eq!(
            spheres[0]["pose"]["position"]["x"]
                .as_f64()
                .unwrap()
                .to_bits(),
            (0.1f64 + 0.2).to_bits()
        );
        assert_eq!(spheres[3]["pose"]["position"]["y"], 7.0);
        let label = scene["entities"][0]["texts"][1]["text"].as_str().unwrap();
        assert_eq!(label, "2 held_down");
        assert_eq!(
            scene["entities"][0]["timestamp"],
            serde_json::json!({"sec": 0, "nsec": 500_000_000})
        );
        assert_eq!(scene["entities"][0]["cubes"], serde_json::json!([]));
        assert_eq!(scene["entities"][3]["frame_id"], "formation");
    }
}
