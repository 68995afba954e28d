//! Scenario files: the JSON schema, loading with errors that name the file,
//! the field and the problem, and the named scenarios shipped in `scenarios/`.
//!
//! Schema (all lengths in metres, angles in radians, world frame with the origin
//! at the arena's lower-left corner, x right, y up):
//!
//! ```json
//! {
//!   "name": "narrow-gap",                 // required, non-empty
//!   "description": "...",                 // optional
//!   "arena": { "width": 10, "height": 10 },  // required; walls enclose it
//!   "obstacles": [ { "x": 1.9, "y": 5, "length": 3.85, "width": 1, "yaw": 0 } ],
//!   "random_obstacles": 0,                // extra 1 x 1 m obstacles drawn per episode
//!   "obstacle_size": 1.0,                 // side of the random obstacles
//!   "load": { "x": 5, "y": 2.4, "yaw": 1.57 },  // optional: random when absent
//!   "goal": { "x": 5, "y": 8.2 },         // optional: random when absent
//!   "min_goal_distance": 2.0,             // for a random goal or load
//!   "robots": [ { "x": 5, "y": 3.4, "yaw": 1.57 } ],  // optional fixed start poses
//!   "max_robots": 12                      // 1..=12
//! }
//! ```
//!
//! Unknown fields are errors, so a typo never silently falls back to a default.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::geometry::{Pose2, Rect, Vec2};

/// Most robots one episode may hold.
pub const MAX_TEAM: u32 = 12;

/// Names of the scenarios shipped with towline, in `scenarios/`.
pub const NAMED: [&str; 5] = ["random", "open", "l-turn", "narrow-gap", "u-turn"];

fn named_source(name: &str) -> Option<&'static str> {
    Some(match name {
        "random" => include_str!("../../../scenarios/random.json"),
        "open" => include_str!("../../../scenarios/open.json"),
        "l-turn" => include_str!("../../../scenarios/l-turn.json"),
        "narrow-gap" => include_str!("../../../scenarios/narrow-gap.json"),
        "u-turn" => include_str!("../../../scenarios/u-turn.json"),
        _ => return None,
    })
}

/// A scenario file could not be used. Displays as `FILE: FIELD: PROBLEM`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{source_name}: {field}: {problem}")]
pub struct ScenarioError {
    /// The file (or named scenario) the error is in.
    pub source_name: String,
    /// Path of the offending field, e.g. `obstacles[2].x`, or `(document)`.
    pub field: String,
    /// What is wrong with it.
    pub problem: String,
}

/// The arena: a walled rectangle with its lower-left corner at the origin.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArenaSpec {
    /// Extent along x (m).
    pub width: f32,
    /// Extent along y (m).
    pub height: f32,
}

/// A fixed rectangular obstacle.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSpec {
    /// Centre x (m).
    pub x: f32,
    /// Centre y (m).
    pub y: f32,
    /// Side along the obstacle's own x axis (m).
    pub length: f32,
    /// Side along the obstacle's own y axis (m).
    pub width: f32,
    /// Orientation (rad). Default 0.
    #[serde(default)]
    pub yaw: f32,
}

/// A pose in a scenario file.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseSpec {
    /// x (m).
    pub x: f32,
    /// y (m).
    pub y: f32,
    /// Heading (rad). Default 0.
    #[serde(default)]
    pub yaw: f32,
}

/// A point in a scenario file.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointSpec {
    /// x (m).
    pub x: f32,
    /// y (m).
    pub y: f32,
}

fn default_max_robots() -> u32 {
    MAX_TEAM
}
fn default_obstacle_size() -> f32 {
    1.0
}
fn default_min_goal_distance() -> f32 {
    2.0
}

/// A validated scenario: everything fixed about a family of episodes. What is
/// left random (obstacles, load, goal, robot placement) is drawn per seed by
/// [`super::map::generate`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Scenario name.
    pub name: String,
    /// Free text.
    #[serde(default)]
    pub description: String,
    /// The walled arena.
    pub arena: ArenaSpec,
    /// Fixed obstacles.
    #[serde(default)]
    pub obstacles: Vec<ObstacleSpec>,
    /// Number of square obstacles drawn at random per episode.
    #[serde(default)]
    pub random_obstacles: u32,
    /// Side of the random obstacles (m). Default 1.
    #[serde(default = "default_obstacle_size")]
    pub obstacle_size: f32,
    /// Fixed load start pose; random when absent.
    #[serde(default)]
    pub load: Option<PoseSpec>,
    /// Fixed goal; random when absent.
    #[serde(default)]
    pub goal: Option<PointSpec>,
    /// Smallest load–goal distance of a random draw (m). Default 2.
    #[serde(default = "default_min_goal_distance")]
    pub min_goal_distance: f32,
    /// Fixed robot start poses (the first n are used); placed at random when absent.
    #[serde(default)]
    pub robots: Option<Vec<PoseSpec>>,
    /// Largest team this scenario has room for (1..=12). Default 12.
    #[serde(default = "default_max_robots")]
    pub max_robots: u32,
}

impl Scenario {
    /// One of the named scenarios shipped with towline (see [`NAMED`]).
    pub fn named(name: &str) -> Result<Scenario, ScenarioError> {
        let src = named_source(name).ok_or_else(|| ScenarioError {
            source_name: name.to_string(),
            field: "(name)".into(),
            problem: format!("no such scenario; known: {}", NAMED.join(", ")),
        })?;
        Scenario::parse(src, &format!("scenarios/{name}.json"))
    }

    /// A named scenario, or else a path to a scenario file.
    pub fn resolve(name_or_path: &str) -> Result<Scenario, ScenarioError> {
        if named_source(name_or_path).is_some() {
            Scenario::named(name_or_path)
        } else {
            Scenario::load(Path::new(name_or_path))
        }
    }

    /// Reads and validates a scenario file.
    pub fn load(path: &Path) -> Result<Scenario, ScenarioError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ScenarioError {
            source_name: name.clone(),
            field: "(file)".into(),
            problem: format!("cannot read: {e}"),
        })?;
        Scenario::parse(&text, &name)
    }

    /// Parses and validates scenario JSON; `source_name` is used in errors.
    pub fn parse(text: &str, source_name: &str) -> Result<Scenario, ScenarioError> {
        let fail = |field: String, problem: String| ScenarioError {
            source_name: source_name.to_string(),
            field,
            problem,
        };
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| fail("(document)".into(), format!("not valid JSON: {e}")))?;
        if !value.is_object() {
            return Err(fail(
                "(document)".into(),
                "expected a JSON object at the top level".into(),
            ));
        }
        let scenario: Scenario = serde_path_to_error::deserialize(value).map_err(|e| {
            let path = e.path().to_string();
            let field = if path == "." || path == "?" || path.is_empty() {
                "(document)".into()
            } else {
                path
            };
            fail(field, e.into_inner().to_string())
        })?;
        scenario.validate().map_err(|(field, problem)| ScenarioError {
            source_name: source_name.to_string(),
            field,
            problem,
        })?;
        Ok(scenario)
    }

    /// Semantic checks beyond the schema: finite, positive, inside the arena,
    /// not inside an obstacle. The error is `(field path, problem)`.
    /// Checks the scenario; the error is (field, problem).
    pub fn validate(&self) -> Result<(), (String, String)> {
        let err = |f: &str, p: String| Err((f.to_string(), p));
        if self.name.trim().is_empty() {
            return err("name", "must not be empty".into());
        }
        let (w, h) = (self.arena.width, self.arena.height);
        for (f, v) in [("arena.width", w), ("arena.height", h)] {
            if !v.is_finite() || !(2.0..=100.0).contains(&v) {
                return err(f, format!("{v} is outside 2..=100 m"));
            }
        }
        let inside = |x: f32, y: f32| x.is_finite() && y.is_finite() && x > 0.0 && x < w && y > 0.0 && y < h;
        for (i, o) in self.obstacles.iter().enumerate() {
            for (f, v) in [("length", o.length), ("width", o.width)] {
                if !v.is_finite() || v <= 0.0 {
                    return err(&format!("obstacles[{i}].{f}"), format!("{v} must be a positive length"));
                }
            }
            if !o.yaw.is_finite() {
                return err(&format!("obstacles[{i}].yaw"), format!("{} is not finite", o.yaw));
            }
            if !inside(o.x, o.y) {
                return err(
                    &format!("obstacles[{i}]"),
                    format!("centre ({}, {}) is outside the {w} x {h} m arena", o.x, o.y),
                );
            }
        }
        if !self.obstacle_size.is_finite() || self.obstacle_size <= 0.0 {
            return err(
                "obstacle_size",
                format!("{} must be a positive length", self.obstacle_size),
            );
        }
        if self.random_obstacles > 0 && self.obstacle_size >= self.arena.width.min(self.arena.height) {
            return err(
                "obstacle_size",
                format!(
                    "{} m does not fit the {} x {} m arena it is placed in at random",
                    self.obstacle_size, self.arena.width, self.arena.height
                ),
            );
        }
        if self.random_obstacles > 200 {
            return err(
                "random_obstacles",
                format!("{} is above the limit of 200", self.random_obstacles),
            );
        }
        if !self.min_goal_distance.is_finite() || self.min_goal_distance < 0.0 {
            return err(
                "min_goal_distance",
                format!("{} must be a non-negative length", self.min_goal_distance),
            );
        }
        if !(1..=MAX_TEAM).contains(&self.max_robots) {
            return err("max_robots", format!("{} is outside 1..={MAX_TEAM}", self.max_robots));
        }
        let obstacles = self.fixed_obstacles();
        let check_free = |field: &str, p: Vec2, clearance: f32| -> Result<(), (String, String)> {
            if let Some(j) = obstacles.iter().position(|o| o.distance_to_point(p) < clearance) {
                return err(
                    field,
                    format!("({}, {}) is within {clearance} m of obstacles[{j}]", p.x, p.y),
                );
            }
            Ok(())
        };
        if let Some(l) = self.load {
            if !inside(l.x, l.y) || !l.yaw.is_finite() {
                return err(
                    "load",
                    format!(
                        "({}, {}, yaw {}) is not a finite pose inside the arena",
                        l.x, l.y, l.yaw
                    ),
                );
            }
            check_free("load", Vec2::new(l.x, l.y), 0.36)?;
        }
        if let Some(g) = self.goal {
            if !inside(g.x, g.y) {
                return err("goal", format!("({}, {}) is outside the {w} x {h} m arena", g.x, g.y));
            }
            check_free("goal", Vec2::new(g.x, g.y), 0.0)?;
        }
        if let Some(robots) = &self.robots {
            if robots.is_empty() {
                return err("robots", "must list at least one pose when present".into());
            }
            if robots.len() > MAX_TEAM as usize {
                return err(
                    "robots",
                    format!("{} poses exceed the limit of {MAX_TEAM}", robots.len()),
                );
            }
            for (i, r) in robots.iter().enumerate() {
                let f = format!("robots[{i}]");
                if !inside(r.x, r.y) || !r.yaw.is_finite() {
                    return err(
                        &f,
                        format!(
                            "({}, {}, yaw {}) is not a finite pose inside the arena",
                            r.x, r.y, r.yaw
                        ),
                    );
                }
                check_free(&f, Vec2::new(r.x, r.y), 0.15)?;
            }
        }
        Ok(())
    }

    /// The fixed obstacles as rectangles.
    pub fn fixed_obstacles(&self) -> Vec<Rect> {
        self.obstacles
            .iter()
            .map(|o| Rect::new(Pose2::new(o.x, o.y, o.yaw), o.length, o.width))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn named_scenarios_parse() {
        for name in NAMED {
            let s = Scenario::named(name).expect(name);
            assert_eq!(s.name, name);
        }
        let err = Scenario::named("nope").unwrap_err();
        assert!(err.to_string().contains("known: random"), "{err}");
    }

    /// Parses `text` and returns (field, problem) of the error.
    fn error_of(text: &str) -> (String, String) {
        let e = Scenario::parse(text, "bad.json").expect_err(text);
        assert_eq!(e.source_name, "bad.json");
        assert!(e.to_string().starts_with("bad.json: "), "{e}");
        (e.field, e.problem)
    }

    const OK: &str = r#"{"name": "t", "arena": {"width": 10, "height": 10}}"#;

    #[test]
    fn minimal_file_parses_with_defaults() {
        let s = Scenario::parse(OK, "ok.json").expect("valid");
        assert_eq!(s.max_robots, 12);
        assert_eq!(s.random_obstacles, 0);
        assert_eq!(s.load, None);
    }

    #[test]
    fn every_malformed_case_names_file_field_and_problem() {
        let cases: &[(&str, &str, &str)] = &[
            // (document, field, words in the problem)
            (
                r#"{"name": "t", "arena": {"width": 10, "height": 10}"#,
                "(document)",
                "EOF",
            ),
            (
                r#"{"arena": {"width": 10, "height": 10}}"#,
                "(document)",
                "missing field `name`",
            ),
            (r#"{"name": "t"}"#, "(document)", "missing field `arena`"),
            (
                r#"{"name": "t", "arena": {"width": 10}}"#,
                "arena",
                "missing field `height`",
            ),
            (
                r#"{"name": "t", "arena": {"width": 10, "height": 10}, "obstacle": []}"#,
                "obstacle",
                "unknown field",
            ),
            (
                r#"{"name": "t", "arena": {"width": "ten", "height": 10}}"#,
                "arena.width",
                "invalid type: string",
            ),
            (
                r#"{"name": "t", "arena": {"width": 10, "height": 10}, "obstacles": [{"x": 1, "y": 1, "length": 1, "width": 1}, {"x": 2, "y": "a", "length": 1, "width": 1}]}"#,
                "obstacles[1].y",
                "invalid type",
            ),
            (
                r#"{"name": "t", "arena": {"width": 1e999, "height": 10}}"#,
                "(document)",
                "out of range at line 1 column",
            ),
            (
                r#"{"name": " ", "arena": {"width": 10, "height": 10}}"#,
                "name",
                "must not be empty",
            ),
            (
                r#"{"name": "t", "arena": {"width": 0.5, "height": 10}}"#,
                "arena.width",
                "outside 2..=100",
            ),
            (
                r#"{"name": "t", "arena": {"width": 10, "height": 10}, "obstacles": [{"x": 1, "y": 1, "length": -1, "width": 1}]}"#,
                "obstacles[0].length",
                "positive length",
            ),
            (
                r#"{"name": "t", "arena": {"width": 10, "height": 10}, "obstacles": [{"x": 11, "y": 1, "length": 1, "width": 1}]}"#,
                "obstacles[0]",
                "outside the 10 x 10 m arena",
            ),
            (
                r#"{"name": "t", "arena": {"width": 10, "height": 6}, "random_obstacles": 2, "obstacle_size": 6}"#,
                "obstacle_size",
                "6 m does not fit the 10 x 6 m arena",
            ),
            (
                r#"{"name": "t", "arena": {"width": 10, "height": 10}, "obstacles": [{"x": 5, "y": 5, "length": 1, "width": 1}], "load": {"x": 5.2, "y": 5}}"#,
                "load",
                "of obstacles[0]",
            ),
            (
                r#"{"name": "t", "arena": {"width": 10, "height": 10}, "goal": {"x": -1, "y": 5}}"#,
                "goal",
                "outside",
            ),
            (
                r#"{"name": "t", "arena": {"width": 10, "height": 10}, "max_robots": 0}"#,
                "max_robots",
                "outside 1..=12",
            ),
            (
                r#"{"name": "t", "arena": {"width": 10, "height": 10}, "max_robots": 13}"#,
                "max_robots",
                "outside 1..=12",
            ),
            (
                r#"{"name": "t", "arena": {"width": 10, "height": 10}, "robots": []}"#,
                "robots",
                "at least one",
            ),
            (
                r#"{"name": "t", "arena": {"width": 10, "height": 10}, "robots": [{"x": 12, "y": 1}]}"#,
                "robots[0]",
                "inside the arena",
            ),
            (
                r#"{"name": "t", "arena": {"width": 10, "height": 10}, "random_obstacles": -1}"#,
                "random_obstacles",
                "invalid value",
            ),
            (
                r#"{"name": "t", "arena": {"width": 10, "height": 10}, "random_obstacles": 500}"#,
                "random_obstacles",
                "limit of 200",
            ),
            (
                r#"{"name": "t", "arena": {"width": 10, "height": 10}, "min_goal_distance": -2}"#,
                "min_goal_distance",
                "non-negative",
            ),
            (r#"[1, 2]"#, "(document)", "JSON object"),
        ];
        for (text, field, words) in cases {
            let (f, problem) = error_of(text);
            assert_eq!(&f, field, "for {text}: {problem}");
            assert!(
                problem.contains(words),
                "for {text}: problem {problem:?} lacks {words:?}"
            );
        }
    }

    #[test]
    fn unreadable_file_names_the_path() {
        let e = Scenario::load(Path::new("/nonexistent/x.json")).unwrap_err();
        assert_eq!(e.source_name, "/nonexistent/x.json");
        assert_eq!(e.field, "(file)");
    }
}
