//! Parameter structs of the simulated world. Every field documents its unit and
//! its default; the defaults are the calibrated ones described in
//! `docs/world.md`.

use serde::{Deserialize, Serialize};

use super::geometry::Vec2;

/// Fixed physical and task constants of the simulation (not randomized).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimParams {
    /// Control period (s): one policy command per robot per period. Default 0.1 (10 Hz).
    pub control_dt: f32,
    /// Physics substeps per control period. Default 10 (a fixed 10 ms physics step).
    pub substeps: u32,
    /// Robot body length along its forward axis (m). Default 0.6 (about a Go1).
    pub robot_length: f32,
    /// Robot body width (m). Default 0.3.
    pub robot_width: f32,
    /// Robot mass (kg). Default 12.
    pub robot_mass: f32,
    /// Largest horizontal force a robot's legs can exert (N), applied to the
    /// PD output as `force_limit` says. Default 10: with μ = 0.5 one robot
    /// pulling straight ahead moves a 1 kg load (4.9 N of friction) and three
    /// are needed for 4.6 kg (22.6 N).
    pub robot_max_force: f32,
    /// How `robot_max_force` limits the PD output. Default
    /// [`ForceLimit::BodyAxes`].
    pub force_limit: ForceLimit,
    /// Largest horizontal force a robot's locomotion puts on its own body
    /// (N) under [`ForceLimit::Traction`]: how fast it tracks a velocity
    /// command while it does not pull. Default 24 (2 m/s² for 12 kg, 0.3 s
    /// from standing to 0.6 m/s). The other force limits ignore it.
    pub robot_body_force: f32,
    /// Largest yaw torque a robot can exert (N·m). Default 3.
    pub robot_max_torque: f32,
    /// Top forward speed command (m/s); also the reward weight α. Default 0.6.
    pub max_forward_speed: f32,
    /// Top backward speed command (m/s, positive). Default 0.3.
    pub max_backward_speed: f32,
    /// Top lateral speed command (m/s, either side). Default 0.3.
    pub max_lateral_speed: f32,
    /// Top yaw-rate command (rad/s, either way). Default 1.0.
    pub max_yaw_rate: f32,
    /// Load edge length (m); the load is a square box. Default 0.5.
    pub load_size: f32,
    /// Gravity used for the load's ground friction (m/s²). Default 9.81.
    pub gravity: f32,
    /// Goal threshold T_d (m): the task is done when the load centre is this
    /// close to the goal. Default 0.5.
    pub goal_threshold: f32,
    /// Local-goal look-ahead along the A* path (m). Default 1.8.
    pub lookahead: f32,
    /// Timeout slope (s per metre of initial load–goal distance). Default 8.
    pub timeout_per_metre: f32,
    /// Timeout offset (s). Default 20.
    pub timeout_offset: f32,
    /// Safety buffer between robots (m): two robots closer than this collide
    /// (robot–robot), as if each body were `min_robot_gap / 2` larger.
    /// Default 0: they collide when they touch (the paper). The paper's
    /// remedy for the collisions it reports ("adding buffers around
    /// obstacles, robots, and the load"); trained with, a policy keeps the
    /// buffer and evaluated without it, the margin is its safety.
    pub min_robot_gap: f32,
}

impl Default for SimParams {
    fn default() -> Self {
        Self {
            control_dt: 0.1,
            substeps: 10,
            robot_length: 0.6,
            robot_width: 0.3,
            robot_mass: 12.0,
            robot_max_force: 10.0,
            force_limit: ForceLimit::default(),
            robot_body_force: 24.0,
            robot_max_torque: 3.0,
            max_forward_speed: 0.6,
            max_backward_speed: 0.3,
            max_lateral_speed: 0.3,
            max_yaw_rate: 1.0,
            load_size: 0.5,
            gravity: 9.81,
            goal_threshold: 0.5,
            lookahead: 1.8,
            timeout_per_metre: 8.0,
            timeout_offset: 20.0,
            min_robot_gap: 0.0,
        }
    }
}

/// How a robot's force limit applies to the horizontal force its PD velocity
/// tracking asks for (docs/world.md, "Robots").
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ForceLimit {
    /// The forward and the lateral component, in the robot's frame, are each
    /// clipped to the limit: one actuator per degree of freedom, as the
    /// paper's MuJoCo robots (a box on x, y and yaw joints, each with its
    /// own force range). Holding position sideways against a cable costs
    /// none of the forward pull; pulling along a diagonal of the robot's
    /// frame reaches √2 × the limit.
    #[default]
    BodyAxes,
    /// The force's norm is clipped to the limit (the former default
    /// physics): whatever a robot spends resisting its cable sideways it
    /// lacks for pulling.
    Norm,
    /// Body tracking and towing limited apart: the force's norm is clipped
    /// to `robot_body_force` (how fast a quadruped's locomotion tracks a
    /// velocity command), and while its cable is taut the force's component
    /// along the cable, away from the load, to `robot_max_force` less the
    /// tension its swing about the attachment puts on the cable (what its
    /// feet's traction can pull with). No heading and no command pulls
    /// steadily harder than the limit, so the towing calibration holds for
    /// every command a policy can send.
    Traction,
}

impl ForceLimit {
    /// Every variant, by its name on the command line and in JSON.
    pub const ALL: [(&'static str, ForceLimit); 3] = [
        ("body-axes", Self::BodyAxes),
        ("norm", Self::Norm),
        ("traction", Self::Traction),
    ];

    /// The horizontal force `force` (world frame, N) of a robot whose
    /// forward axis is the unit vector `heading` (cos yaw, sin yaw), after
    /// the limit `max` (N); `taut_cable` is, while its cable is taut, the
    /// unit vector from its attachment point to the robot and the tension
    /// its swing about the attachment already puts on the cable (m·v²/ℓ of
    /// its velocity across the cable, N), and `body_max` its body-tracking
    /// limit (both read by [`ForceLimit::Traction`] only).
    pub fn apply(self, force: Vec2, heading: Vec2, taut_cable: Option<(Vec2, f32)>, max: f32, body_max: f32) -> Vec2 {
        let clip_norm = |f: Vec2, max: f32| {
            let norm = f.length();
            if norm > max {
                f * (max / norm)
            } else {
                f
            }
        };
        match self {
            Self::BodyAxes => {
                let (c, s) = (heading.x, heading.y);
                let forward = (c * force.x + s * force.y).clamp(-max, max);
                let lateral = (c * force.y - s * force.x).clamp(-max, max);
                Vec2::new(c * forward - s * lateral, s * forward + c * lateral)
            }
            Self::Norm => clip_norm(force, max),
            Self::Traction => {
                let f = clip_norm(force, body_max);
                match taut_cable {
                    Some((u, swing)) if f.dot(u) > max - swing => f - u * (f.dot(u) - (max - swing)),
                    _ => f,
                }
            }
        }
    }

    /// This variant's name (`body-axes`, `norm` or `traction`).
    pub fn name(self) -> &'static str {
        match self {
            Self::BodyAxes => "body-axes",
            Self::Norm => "norm",
            Self::Traction => "traction",
        }
    }
}

impl std::str::FromStr for ForceLimit {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL.iter().find(|(n, _)| *n == s).map(|(_, v)| *v).ok_or_else(|| {
            let names: Vec<String> = Self::ALL.iter().map(|(n, _)| format!("`{n}`")).collect();
            format!("{s:?} is not one of {}", names.join(", "))
        })
    }
}

/// Checks a safety buffer between robots (`SimParams::min_robot_gap`):
/// a number of metres in [0, 1). The error says what is wrong; callers
/// name the field.
pub fn check_min_robot_gap(gap: f32) -> Result<(), String> {
    if (0.0..1.0).contains(&gap) {
        Ok(())
    } else {
        Err(format!("{gap} m is not a number in [0, 1)"))
    }
}

impl SimParams {
    /// Checks that every value is finite and physically meaningful; the
    /// error names the field.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let positive = [
            ("control_dt", self.control_dt),
            ("robot_length", self.robot_length),
            ("robot_width", self.robot_width),
            ("robot_mass", self.robot_mass),
            ("robot_max_force", self.robot_max_force),
            ("robot_body_force", self.robot_body_force),
            ("robot_max_torque", self.robot_max_torque),
            ("max_forward_speed", self.max_forward_speed),
            ("load_size", self.load_size),
            ("gravity", self.gravity),
            ("goal_threshold", self.goal_threshold),
            ("lookahead", self.lookahead),
        ];
        let non_negative = [
            ("max_backward_speed", self.max_backward_speed),
            ("max_lateral_speed", self.max_lateral_speed),
            ("max_yaw_rate", self.max_yaw_rate),
            ("timeout_per_metre", self.timeout_per_metre),
            ("timeout_offset", self.timeout_offset),
        ];
        let bad = |name: &str, problem: String| Err((format!("sim.{name}"), problem));
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0 && v < 1e6) {
                return bad(name, format!("{v} is not a number in (0, 1e6)"));
            }
        }
        for (name, v) in non_negative {
            if !(v.is_finite() && (0.0..1e6).contains(&v)) {
                return bad(name, format!("{v} is not a number in [0, 1e6)"));
            }
        }
        if let Err(problem) = check_min_robot_gap(self.min_robot_gap) {
            return bad("min_robot_gap", problem);
        }
        if !(1..=1000).contains(&self.substeps) {
            return bad("substeps", format!("{} is outside 1..=1000", self.substeps));
        }
        if self.control_dt > 10.0 {
            return bad("control_dt", format!("{} s is longer than 10 s", self.control_dt));
        }
        Ok(())
    }

    /// The physics step (s): control period / substeps.
    pub fn physics_dt(&self) -> f32 {
        self.control_dt / self.substeps as f32
    }

    /// The reward weight α of the task-completion term: the robots' top speed.
    pub fn alpha(&self) -> f32 {
        self.max_forward_speed
    }

    /// Episode time limit (s) for an initial load–goal distance `d` (m):
    /// T_max = 8·d + 20 with the defaults.
    pub fn timeout(&self, d: f32) -> f32 {
        self.timeout_per_metre * d + self.timeout_offset
    }
}

/// A closed interval `[lo, hi]` a parameter is drawn from uniformly. In
/// JSON, `{"lo": 0.8, "hi": 5.0}`, or a single number for a fixed value
/// (`4.6` reads as `{"lo": 4.6, "hi": 4.6}`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Range {
    /// Lower bound.
    pub lo: f32,
    /// Upper bound (≥ lo; equal bounds fix the value).
    pub hi: f32,
}

impl<'de> Deserialize<'de> for Range {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        /// Both bounds, as the object form names them.
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct Bounds {
            lo: f32,
            hi: f32,
        }
        struct Visitor;
        impl<'de> serde::de::Visitor<'de> for Visitor {
            type Value = Range;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str(r#"a number (a fixed value) or {"lo": …, "hi": …}"#)
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<Range, E> {
                Ok(Range::fixed(v as f32))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Range, E> {
                Ok(Range::fixed(v as f32))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Range, E> {
                Ok(Range::fixed(v as f32))
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, map: A) -> Result<Range, A::Error> {
                let b = Bounds::deserialize(serde::de::value::MapAccessDeserializer::new(map))?;
                Ok(Range::new(b.lo, b.hi))
            }
        }
        d.deserialize_any(Visitor)
    }
}

impl Range {
    /// A range from its bounds.
    pub const fn new(lo: f32, hi: f32) -> Self {
        Self { lo, hi }
    }

    /// The mid-point, used as the nominal value.
    pub fn mid(&self) -> f32 {
        0.5 * (self.lo + self.hi)
    }

    /// A range that always gives `v`.
    pub const fn fixed(v: f32) -> Self {
        Self { lo: v, hi: v }
    }
}

/// Ranges of the per-episode domain randomization (the paper's PD gains,
/// friction, load mass, cable length and observation noise).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RandomizationParams {
    /// Proportional gain of the linear velocity tracking (1/s), per robot. Default [3, 8].
    pub kp_linear: Range,
    /// Derivative gain of the linear velocity tracking (dimensionless), per robot. Default [0, 0.1].
    pub kd_linear: Range,
    /// Proportional gain of the yaw-rate tracking (1/s), per robot. Default [3, 8].
    pub kp_yaw: Range,
    /// Derivative gain of the yaw-rate tracking (dimensionless), per robot. Default [0, 0.1].
    pub kd_yaw: Range,
    /// Coulomb friction coefficient between load and ground. Default [0.35, 0.65].
    pub friction: Range,
    /// Load mass (kg). Default [0.8, 5.0] (the paper's 1 kg and 4.6 kg inside).
    /// The draw is capped so that the team can move the load at all (see
    /// `feasible_force_margin`): an impossible episode teaches nothing.
    pub load_mass: Range,
    /// The team's combined force limit must exceed the load's friction
    /// μ·m·g by this factor: the mass draw is capped at
    /// n·F_max / (margin·μ·g). Default 1.2. Set 0 to disable the cap.
    pub feasible_force_margin: f32,
    /// Cable length (m), per robot. Default [0.9, 1.1].
    pub cable_length: Range,
    /// Standard deviation of the Gaussian noise on observed positions (m). Default [0, 0.02].
    pub obs_noise: Range,
}

impl Default for RandomizationParams {
    fn default() -> Self {
        Self {
            kp_linear: Range::new(3.0, 8.0),
            kd_linear: Range::new(0.0, 0.1),
            kp_yaw: Range::new(3.0, 8.0),
            kd_yaw: Range::new(0.0, 0.1),
            friction: Range::new(0.35, 0.65),
            load_mass: Range::new(0.8, 5.0),
            feasible_force_margin: 1.2,
            cable_length: Range::new(0.9, 1.1),
            obs_noise: Range::new(0.0, 0.02),
        }
    }
}

impl RandomizationParams {
    /// Every range collapsed to its mid-point: the nominal, deterministic dynamics.
    pub fn nominal(&self) -> Self {
        let f = |r: Range| Range::fixed(r.mid());
        Self {
            kp_linear: f(self.kp_linear),
            kd_linear: f(self.kd_linear),
            kp_yaw: f(self.kp_yaw),
            kd_yaw: f(self.kd_yaw),
            friction: f(self.friction),
            load_mass: f(self.load_mass),
            feasible_force_margin: self.feasible_force_margin,
            cable_length: f(self.cable_length),
            obs_noise: f(self.obs_noise),
        }
    }

    /// Checks that every range is finite, ordered and physically meaningful;
    /// the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        let fields = [
            ("kp_linear", self.kp_linear, 0.0),
            ("kd_linear", self.kd_linear, 0.0),
            ("kp_yaw", self.kp_yaw, 0.0),
            ("kd_yaw", self.kd_yaw, 0.0),
            ("friction", self.friction, 0.0),
            ("load_mass", self.load_mass, 1e-3),
            ("cable_length", self.cable_length, 0.3),
            ("obs_noise", self.obs_noise, 0.0),
        ];
        if !self.feasible_force_margin.is_finite() || self.feasible_force_margin < 0.0 {
            return Err(format!(
                "feasible_force_margin: {} must be a finite non-negative factor",
                self.feasible_force_margin
            ));
        }
        for (name, r, min) in fields {
            if !(r.lo.is_finite() && r.hi.is_finite()) {
                return Err(format!("{name}: bounds must be finite, got [{}, {}]", r.lo, r.hi));
            }
            if r.lo > r.hi {
                return Err(format!("{name}: lo {} is above hi {}", r.lo, r.hi));
            }
            if r.lo < min {
                return Err(format!("{name}: lo {} is below the minimum {min}", r.lo));
            }
        }
        Ok(())
    }
}

/// A parameter file could not be used. Displays as `FILE: FIELD: PROBLEM`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {field}: {problem}")]
pub struct ConfigError {
    /// The file.
    pub file: String,
    /// Path of the offending field, or `(document)`.
    pub field: String,
    /// What is wrong.
    pub problem: String,
}

/// Reads a JSON parameter file (e.g. [`RandomizationParams`]); unset fields
/// keep their defaults, unknown fields are errors.
pub fn load_json<T: serde::de::DeserializeOwned>(path: &std::path::Path) -> Result<T, ConfigError> {
    parse_json(&read_text(path)?, &path.display().to_string())
}

fn read_text(path: &std::path::Path) -> Result<String, ConfigError> {
    std::fs::read_to_string(path).map_err(|e| ConfigError {
        file: path.display().to_string(),
        field: "(file)".into(),
        problem: format!("cannot read: {e}"),
    })
}

/// Parses JSON parameters from `text`; `file` names the source in errors,
/// and the error names the offending field.
pub fn parse_json<T: serde::de::DeserializeOwned>(text: &str, file: &str) -> Result<T, ConfigError> {
    let de = &mut serde_json::Deserializer::from_str(text);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let field = if path == "." || path == "?" {
            "(document)".to_string()
        } else {
            path
        };
        ConfigError {
            file: file.to_string(),
            field,
            problem: e.into_inner().to_string(),
        }
    })
}

impl RandomizationParams {
    /// Reads and validates a randomization file.
    pub fn load(path: &std::path::Path) -> Result<Self, ConfigError> {
        Self::parse(&read_text(path)?, &path.display().to_string())
    }

    /// Parses and validates randomization JSON; `file` names the source in errors.
    pub fn parse(text: &str, file: &str) -> Result<Self, ConfigError> {
        let p: Self = parse_json(text, file)?;
        p.validate().map_err(|problem| {
            let (field, problem) = problem
                .split_once(": ")
                .map(|(f, p)| (f.to_string(), p.to_string()))
                .unwrap_or(("(document)".into(), problem));
            ConfigError {
                file: file.to_string(),
                field,
                problem,
            }
        })?;
        Ok(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Vec2, b: Vec2) -> bool {
        (a - b).length() < 1e-5
    }

    /// The forward axis of a robot facing `yaw`.
    fn facing(yaw: f32) -> Vec2 {
        Vec2::new(yaw.cos(), yaw.sin())
    }

    #[test]
    fn body_axes_limit_each_component_in_the_robot_frame_norm_limits_the_length() {
        let half_pi = std::f32::consts::FRAC_PI_2;
        // 20 N forward and 20 N to the left of a robot facing +x.
        let f = Vec2::new(20.0, 20.0);
        assert!(close(
            ForceLimit::BodyAxes.apply(f, facing(0.0), None, 10.0, 24.0),
            Vec2::new(10.0, 10.0)
        ));
        let n = 10.0 / 2f32.sqrt();
        assert!(close(
            ForceLimit::Norm.apply(f, facing(0.0), None, 10.0, 24.0),
            Vec2::new(n, n)
        ));
        // Facing +y, the same world force is 20 N forward and 20 N to its
        // right: still each clipped to 10 N.
        assert!(close(
            ForceLimit::BodyAxes.apply(f, facing(half_pi), None, 10.0, 24.0),
            Vec2::new(10.0, 10.0)
        ));
        // 30 N straight ahead of a robot facing +y, 3 N sideways: the
        // sideways part is kept whole, the forward part clipped.
        let ahead = Vec2::new(3.0, 30.0);
        assert!(close(
            ForceLimit::BodyAxes.apply(ahead, facing(half_pi), None, 10.0, 24.0),
            Vec2::new(3.0, 10.0)
        ));
        let norm = ForceLimit::Norm.apply(ahead, facing(half_pi), None, 10.0, 24.0);
        assert!((norm.length() - 10.0).abs() < 1e-4 && norm.x < 1.0, "{norm:?}");
        // Within the limit every mode leaves the force as it is.
        let small = Vec2::new(-4.0, 5.0);
        for (_, limit) in ForceLimit::ALL {
            assert!(
                close(limit.apply(small, facing(0.7), None, 10.0, 24.0), small),
                "{limit:?}"
            );
        }
    }

    #[test]
    fn traction_limits_the_body_by_norm_and_the_pull_along_a_taut_cable() {
        // 30 N toward +x: clipped to the 24 N body limit while slack.
        let f = Vec2::new(30.0, 0.0);
        assert!(close(
            ForceLimit::Traction.apply(f, facing(0.3), None, 10.0, 24.0),
            Vec2::new(24.0, 0.0)
        ));
        // With the cable taut along +x only 10 N pulls along it, for any
        // heading; a sideways part stays whole.
        let along = Vec2::new(1.0, 0.0);
        for yaw in [0.0, 0.8, 2.0, -2.5] {
            let g = ForceLimit::Traction.apply(Vec2::new(20.0, 12.0), facing(yaw), Some((along, 0.0)), 10.0, 24.0);
            assert!(close(g, Vec2::new(10.0, 12.0)), "{yaw}: {g:?}");
        }
        // A robot swinging about its attachment already pulls with its
        // swing: 4 N of it leaves 6 N to pull with.
        let g = ForceLimit::Traction.apply(Vec2::new(20.0, 0.0), facing(0.0), Some((along, 4.0)), 10.0, 24.0);
        assert!(close(g, Vec2::new(6.0, 0.0)), "{g:?}");
        // Toward the load (against the cable) nothing is taken away.
        let back = Vec2::new(-15.0, 0.0);
        assert!(close(
            ForceLimit::Traction.apply(back, facing(0.0), Some((along, 0.0)), 10.0, 24.0),
            back
        ));
    }

    #[test]
    fn force_limits_parse_by_name_and_refuse_others() {
        for (name, limit) in ForceLimit::ALL {
            assert_eq!(name.parse::<ForceLimit>(), Ok(limit));
            assert_eq!(limit.name(), name);
            assert_eq!(serde_json::to_string(&limit).expect("json"), format!("\"{name}\""));
        }
        assert_eq!(ForceLimit::default(), ForceLimit::BodyAxes);
        assert_eq!(
            "sideways".parse::<ForceLimit>(),
            Err("\"sideways\" is not one of `body-axes`, `norm`, `traction`".to_string())
        );
        let e = parse_json::<SimParams>(r#"{"force_limit": "sideways"}"#, "sim.json").expect_err("unknown");
        assert_eq!(e.field, "force_limit");
        assert!(e.problem.contains("unknown variant `sideways`"), "{}", e.problem);
    }

    #[test]
    fn a_range_reads_as_bounds_or_as_one_fixed_number() {
        let p = RandomizationParams::parse(
            r#"{"load_mass": 4.6, "friction": {"lo": 0.4, "hi": 0.5}, "cable_length": 1}"#,
            "r.json",
        )
        .expect("parses");
        assert_eq!(p.load_mass, Range::fixed(4.6));
        assert_eq!(p.friction, Range::new(0.4, 0.5));
        assert_eq!(p.cable_length, Range::fixed(1.0));
        assert_eq!(p.kp_linear, RandomizationParams::default().kp_linear);
        let e = RandomizationParams::parse(r#"{"load_mass": "heavy"}"#, "r.json").expect_err("a string");
        assert_eq!(e.field, "load_mass");
        assert!(
            e.problem.contains(r#"a number (a fixed value) or {"lo": …, "hi": …}"#),
            "{}",
            e.problem
        );
        let e = RandomizationParams::parse(r#"{"load_mass": {"lo": 1, "high": 2}}"#, "r.json").expect_err("a typo");
        assert!(e.problem.contains("unknown field `high`"), "{}", e.problem);
    }
}
