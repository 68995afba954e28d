//! Evaluation on unseen random maps: the paper's Table I (success rate,
//! average load speed ± sd, heading cosine similarity ± sd) per team size.
//!
//! Evaluation seeds start at [`EVAL_SEED_BASE`] unless a user picks another
//! first seed; training seeds are drawn below it, so no evaluation map is
//! ever seen in training.

use std::collections::BTreeMap;

use crate::decentralized::run_episode;
use serde::{Deserialize, Serialize};
use towline_core::policy::Policy;
use towline_server::world::metrics::EpisodeMetrics;
use towline_server::world::params::{ForceLimit, RandomizationParams};
use towline_server::world::scenario::Scenario;
use towline_server::world::{EndCause, Episode, EpisodeConfig, EpisodeError};

/// First seed of the evaluation maps (map i uses seed base + i).
pub const EVAL_SEED_BASE: u64 = 1 << 40;

/// Mean and (population) standard deviation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MeanSd {
    /// Mean.
    pub mean: f64,
    /// Standard deviation.
    pub sd: f64,
}

impl MeanSd {
    /// Of a sample (0 ± 0 when empty).
    pub fn of(xs: &[f64]) -> Self {
        if xs.is_empty() {
            return Self { mean: 0.0, sd: 0.0 };
        }
        let n = xs.len() as f64;
        let mean = xs.iter().sum::<f64>() / n;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        Self { mean, sd: var.sqrt() }
    }
}

/// One row of Table I.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TableRow {
    /// Team size.
    pub robots: usize,
    /// Maps run.
    pub maps: usize,
    /// Fraction of episodes that reached the goal.
    pub success_rate: f64,
    /// Average load speed (m/s) over successful episodes.
    pub load_speed: MeanSd,
    /// Heading cosine similarity over successful episodes.
    pub heading_cosine: MeanSd,
    /// Episodes ended by collision.
    pub collisions: usize,
    /// Episodes ended by timeout.
    pub timeouts: usize,
    /// The collisions by what touched what ([`Contact::kind`]: e.g.
    /// `robot-obstacle`, `load-wall`).
    #[serde(default)]
    pub collisions_by_kind: BTreeMap<String, usize>,
    /// Success by how hard the load is to pull ([`MapLoad::pull`]), one bin
    /// per [`PULL_BIN_EDGES`] interval.
    #[serde(default)]
    pub success_by_pull: Vec<PullBin>,
}

/// Edges of the pull bins success is broken down by: [0, 0.4), [0.4, 0.6),
/// [0.6, 0.8), [0.8, ∞). Below 0.4 the team has over twice the force the
/// load needs; from 0.8 its robots must pull almost in line.
pub const PULL_BIN_EDGES: [f32; 3] = [0.4, 0.6, 0.8];

/// The pull bins `[from, to)` of [`PULL_BIN_EDGES`], the last one open.
fn pull_bins() -> impl Iterator<Item = (f32, Option<f32>)> {
    let lower = std::iter::once(0.0).chain(PULL_BIN_EDGES);
    let upper = PULL_BIN_EDGES.map(Some).into_iter().chain([None]);
    lower.zip(upper)
}

/// Success among the maps whose load's pull falls in `[from, to)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PullBin {
    /// Lower edge (inclusive).
    pub from: f32,
    /// Upper edge (exclusive); `None` for the open last bin.
    pub to: Option<f32>,
    /// Maps in the bin.
    pub maps: usize,
    /// Fraction of them that reached the goal (0 for an empty bin).
    pub success_rate: f64,
}

/// Success per pull bin of episodes `metrics` run on maps with `loads` (in
/// the same order).
fn success_by_pull(metrics: &[EpisodeMetrics], loads: &[MapLoad]) -> Vec<PullBin> {
    pull_bins()
        .map(|(from, to)| {
            let inside = |l: &MapLoad| l.pull >= from && to.is_none_or(|t| l.pull < t);
            let (maps, goals) = metrics
                .iter()
                .zip(loads)
                .filter(|(_, l)| inside(l))
                .fold((0, 0), |(n, g), (m, _)| (n + 1, g + usize::from(m.success)));
            PullBin {
                from,
                to,
                maps,
                success_rate: goals as f64 / maps.max(1) as f64,
            }
        })
        .collect()
}

impl TableRow {
    /// Aggregates per-episode metrics of maps with `loads` (from
    /// [`map_loads`], in the same order).
    pub fn from_metrics(robots: usize, metrics: &[EpisodeMetrics], loads: &[MapLoad]) -> Self {
        let ok: Vec<&EpisodeMetrics> = metrics.iter().filter(|m| m.success).collect();
        let count = |name: &str| metrics.iter().filter(|m| m.end.map(|e| e.name()) == Some(name)).count();
        Self {
            robots,
            maps: metrics.len(),
            success_rate: ok.len() as f64 / metrics.len().max(1) as f64,
            load_speed: MeanSd::of(&ok.iter().map(|m| m.avg_load_speed as f64).collect::<Vec<_>>()),
            heading_cosine: MeanSd::of(&ok.iter().map(|m| m.heading_cosine as f64).collect::<Vec<_>>()),
            collisions: count("collision"),
            timeouts: count("timeout"),
            collisions_by_kind: metrics
                .iter()
                .filter_map(|m| match m.end {
                    Some(EndCause::Collision { contact }) => Some(contact.kind()),
                    _ => None,
                })
                .fold(BTreeMap::new(), |mut kinds, k| {
                    *kinds.entry(k).or_insert(0) += 1;
                    kinds
                }),
            success_by_pull: success_by_pull(metrics, loads),
        }
    }
}

/// The maps an evaluation runs: map `k` is `scenario` for a team of
/// `robots` with seed `first_seed + k`, its robots' force limit applied as
/// `force_limit` and its draws from `randomization`.
#[derive(Clone, Debug)]
pub struct MapSet {
    /// Scenario the maps are drawn from.
    pub scenario: Scenario,
    /// Team size.
    pub robots: usize,
    /// Seed of map 0 (default [`EVAL_SEED_BASE`]).
    pub first_seed: u64,
    /// How the robots' force limit applies.
    pub force_limit: ForceLimit,
    /// Domain-randomization ranges the maps draw from.
    pub randomization: RandomizationParams,
}

impl MapSet {
    /// The default held-out maps of `scenario` for `robots` robots: seeds
    /// from [`EVAL_SEED_BASE`], default physics and randomization.
    pub fn new(scenario: &Scenario, robots: usize) -> Self {
        Self {
            scenario: scenario.clone(),
            robots,
            first_seed: EVAL_SEED_BASE,
            force_limit: ForceLimit::default(),
            randomization: RandomizationParams::default(),
        }
    }

    /// The seed of map `k`.
    pub fn seed(&self, k: usize) -> u64 {
        self.first_seed.wrapping_add(k as u64)
    }

    /// The episode configuration of map `k`.
    pub fn config(&self, k: usize) -> EpisodeConfig {
        let mut config = EpisodeConfig::new(self.scenario.clone(), self.robots, self.seed(k));
        config.sim.force_limit = self.force_limit;
        config.randomization = self.randomization.clone();
        config
    }
}

/// Runs the first `maps` maps of `set`, one policy instance per robot, on
/// `threads` threads. Results are in map order and independent of the
/// thread count.
pub fn evaluate(
    set: &MapSet,
    maps: usize,
    threads: usize,
    make_policy: &(dyn Fn(u64) -> Box<dyn Policy> + Sync),
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<EpisodeMetrics>, EpisodeError> {
    let threads = threads.max(1);
    let mut results: Vec<Option<Result<EpisodeMetrics, EpisodeError>>> = (0..maps).map(|_| None).collect();
    let chunk = maps.div_ceil(threads).max(1);
    std::thread::scope(|s| {
        for (c, out) in results.chunks_mut(chunk).enumerate() {
            s.spawn(move || {
                for (k, slot) in out.iter_mut().enumerate() {
                    let config = set.config(c * chunk + k);
                    *slot = Some(Episode::new(config).and_then(|mut e| run_episode(&mut e, make_policy, |_| {})));
                    progress();
                }
            });
        }
    });
    results
        .into_iter()
        .map(|r| r.unwrap_or(Err(EpisodeError::Ended("not run"))))
        .collect()
}

/// How one episode ended, as `episodes.csv` writes it: `goal`, `timeout`,
/// `collision:robot-obstacle` (what touched what), ...
pub fn end_label(m: &EpisodeMetrics) -> String {
    match m.end {
        Some(EndCause::Collision { contact }) => format!("collision:{}", contact.kind()),
        Some(end) => end.name().to_string(),
        None => "running".to_string(),
    }
}

/// The load an evaluation map draws, for reading results by how hard the
/// team must pull.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapLoad {
    /// Load–ground friction coefficient μ.
    pub friction: f32,
    /// Load mass (kg).
    pub load_mass: f32,
    /// The load's friction force μ·m·g over the team's summed force limits:
    /// 0.5 = half the team's strength moves it, 1 = only all of it.
    pub pull: f32,
}

/// The load of each of the first `maps` maps of `set` (the episodes are
/// rebuilt from their seeds; nothing is stepped).
pub fn map_loads(set: &MapSet, maps: usize) -> Result<Vec<MapLoad>, EpisodeError> {
    let robots = set.robots;
    (0..maps)
        .map(|k| {
            let config = set.config(k);
            let sim = config.sim.clone();
            let e = Episode::new(config)?;
            let (friction, load_mass) = (e.world().friction(), e.world().load_mass());
            Ok(MapLoad {
                friction,
                load_mass,
                pull: friction * load_mass * sim.gravity / (robots as f32 * sim.robot_max_force),
            })
        })
        .collect()
}

/// The header line of `episodes.csv`.
pub const EPISODES_CSV_HEADER: &str =
    "policy,robots,map,seed,end,steps,duration_s,avg_load_speed,heading_cosine,friction,load_mass_kg,pull\n";

/// Every episode of one table on the maps of `set`, one CSV line each
/// (under [`EPISODES_CSV_HEADER`]): which maps fail, how, how soon and under
/// how heavy a load (`loads` from [`map_loads`]), for a reader's own analysis.
pub fn episodes_csv(policy: &str, set: &MapSet, metrics: &[EpisodeMetrics], loads: &[MapLoad]) -> String {
    let robots = set.robots;
    let mut s = String::new();
    for (k, (m, l)) in metrics.iter().zip(loads).enumerate() {
        s += &format!(
            "{policy},{robots},{k},{},{},{},{:.2},{:.4},{:.4},{:.3},{:.3},{:.3}\n",
            set.seed(k),
            end_label(m),
            m.steps,
            m.duration,
            m.avg_load_speed,
            m.heading_cosine,
            l.friction,
            l.load_mass,
            l.pull
        );
    }
    s
}

/// " (robot-obstacle 3, load-wall 1)", most first; empty for none.
fn collision_kinds(kinds: &BTreeMap<String, usize>) -> String {
    if kinds.is_empty() {
        return String::new();
    }
    let mut v: Vec<_> = kinds.iter().collect();
    v.sort_by(|a, b| b.1.cmp(a.1).then(a.0.cmp(b.0)));
    let parts: Vec<String> = v.iter().map(|(k, n)| format!("{k} {n}")).collect();
    format!(" ({})", parts.join(", "))
}

/// Table I as markdown.
pub fn markdown(rows: &[TableRow]) -> String {
    let mut s = String::from("| robots | maps | success rate | avg load speed (m/s) | heading cosine similarity | collisions | timeouts |\n|---|---|---|---|---|---|---|\n");
    for r in rows {
        s.push_str(&format!(
            "| {} | {} | {:.2} % | {:.2} ± {:.2} | {:.2} ± {:.2} | {}{} | {} |\n",
            r.robots,
            r.maps,
            100.0 * r.success_rate,
            r.load_speed.mean,
            r.load_speed.sd,
            r.heading_cosine.mean,
            r.heading_cosine.sd,
            r.collisions,
            collision_kinds(&r.collisions_by_kind),
            r.timeouts
        ));
    }
    s
}

/// Success by pull per team size as markdown, under its caption: which
/// loads the team fails on.
pub fn pull_markdown(rows: &[TableRow]) -> String {
    let heads: Vec<String> = pull_bins()
        .map(|(from, to)| match to {
            Some(to) => format!("pull {from:.1}–{to:.1}"),
            None => format!("pull ≥ {from:.1}"),
        })
        .collect();
    let mut s = format!(
        "success by pull (the load's friction μ·m·g over the team's summed force limits)\n\n| robots | {} |\n|---|{}\n",
        heads.join(" | "),
        "---|".repeat(heads.len())
    );
    for r in rows {
        let cells: Vec<String> = r
            .success_by_pull
            .iter()
            .map(|b| format!("{:.1} % of {}", 100.0 * b.success_rate, b.maps))
            .collect();
        s += &format!("| {} | {} |\n", r.robots, cells.join(" | "));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use towline_server::world::params::Range;

    #[test]
    fn mean_sd() {
        let m = MeanSd::of(&[1.0, 3.0]);
        assert_eq!((m.mean, m.sd), (2.0, 1.0));
    }

    #[test]
    fn collisions_are_counted_by_what_touched_what() {
        use towline_core::contact::{BodyRef, Contact};
        use towline_server::world::RobotId;
        let ended = |end: EndCause| EpisodeMetrics {
            success: matches!(end, EndCause::Goal),
            end: Some(end),
            duration: 10.0,
            steps: 100,
            avg_load_speed: 0.3,
            heading_cosine: 1.0,
        };
        let hit = |a, b| EndCause::Collision {
            contact: Contact::new(a, b),
        };
        let metrics = [
            ended(hit(BodyRef::Obstacle(3), BodyRef::Robot(RobotId(0)))),
            ended(hit(BodyRef::Robot(RobotId(1)), BodyRef::Obstacle(0))),
            ended(hit(BodyRef::Wall(2), BodyRef::Load)),
            ended(EndCause::Goal),
            ended(EndCause::Timeout),
        ];
        let load = MapLoad {
            friction: 0.5,
            load_mass: 2.0,
            pull: 0.49,
        };
        let row = TableRow::from_metrics(2, &metrics, &[load; 5]);
        assert_eq!((row.collisions, row.timeouts), (3, 1));
        assert_eq!(row.collisions_by_kind.get("robot-obstacle"), Some(&2));
        assert_eq!(row.collisions_by_kind.get("load-wall"), Some(&1));
        assert_eq!(row.collisions_by_kind.len(), 2);
        assert!(markdown(&[row]).contains("| 3 (robot-obstacle 2, load-wall 1) | 1 |"));
        let set = MapSet::new(&Scenario::named("random").unwrap(), 2);
        let csv = EPISODES_CSV_HEADER.to_string() + &episodes_csv("baseline", &set, &metrics, &[load; 5]);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 6);
        assert_eq!(
            lines[1],
            format!("baseline,2,0,{EVAL_SEED_BASE},collision:robot-obstacle,100,10.00,0.3000,1.0000,0.500,2.000,0.490")
        );
        assert!(lines[3].contains(",collision:load-wall,"), "{}", lines[3]);
        assert!(lines[4].contains(",goal,") && lines[5].contains(",timeout,"));
    }

    #[test]
    fn success_is_binned_by_pull() {
        let ended = |success| EpisodeMetrics {
            success,
            end: Some(if success { EndCause::Goal } else { EndCause::Timeout }),
            duration: 10.0,
            steps: 100,
            avg_load_speed: 0.3,
            heading_cosine: 1.0,
        };
        let load = |pull| MapLoad {
            friction: 0.5,
            load_mass: 1.0,
            pull,
        };
        // Bin edges are inclusive below: 0.4 is in the second bin, 0.8 in the last.
        let metrics = [ended(true), ended(false), ended(true), ended(true), ended(false)];
        let loads = [load(0.1), load(0.4), load(0.59), load(0.8), load(0.95)];
        let row = TableRow::from_metrics(3, &metrics, &loads);
        let got: Vec<(f32, Option<f32>, usize, f64)> = row
            .success_by_pull
            .iter()
            .map(|b| (b.from, b.to, b.maps, b.success_rate))
            .collect();
        assert_eq!(
            got,
            [
                (0.0, Some(0.4), 1, 1.0),
                (0.4, Some(0.6), 2, 0.5),
                (0.6, Some(0.8), 0, 0.0),
                (0.8, None, 2, 0.5)
            ]
        );
        let md = pull_markdown(&[row]);
        assert!(
            md.starts_with(
                "success by pull (the load's friction μ·m·g over the team's summed force limits)\n\n| robots | pull 0.0–0.4 | pull 0.4–0.6 | pull 0.6–0.8 | pull ≥ 0.8 |\n|---|---|---|---|---|\n"
            ),
            "{md}"
        );
        assert!(
            md.ends_with("| 3 | 100.0 % of 1 | 50.0 % of 2 | 0.0 % of 0 | 50.0 % of 2 |\n"),
            "{md}"
        );
    }

    #[test]
    fn map_loads_stay_within_what_the_team_can_pull() {
        let scenario = Scenario::named("random").unwrap();
        let loads = map_loads(&MapSet::new(&scenario, 2), 16).unwrap();
        assert_eq!(loads.len(), 16);
        for l in &loads {
            // The default mass cap: the team's force is ≥ 1.2 × the friction.
            assert!(l.pull > 0.0 && l.pull <= 1.0 / 1.2 + 1e-4, "{l:?}");
            assert!((0.35..=0.65).contains(&l.friction), "{l:?}");
            let want = l.friction * l.load_mass * 9.81 / 20.0;
            assert!((l.pull - want).abs() < 1e-5, "{l:?}");
        }
        // The same seeds draw the same loads.
        assert_eq!(loads, map_loads(&MapSet::new(&scenario, 2), 16).unwrap());
    }

    #[test]
    fn a_map_set_draws_from_its_first_seed_and_its_randomization() {
        let scenario = Scenario::named("random").unwrap();
        let default = MapSet::new(&scenario, 2);
        assert_eq!((default.seed(0), default.seed(7)), (EVAL_SEED_BASE, EVAL_SEED_BASE + 7));
        // A later first seed is the default set shifted: its map 0 is map 5.
        let shifted = MapSet {
            first_seed: EVAL_SEED_BASE + 5,
            ..default.clone()
        };
        assert_eq!(map_loads(&shifted, 3).unwrap(), map_loads(&default, 8).unwrap()[5..]);
        // A fixed load mass and friction reach every map.
        let randomization = RandomizationParams {
            load_mass: Range::fixed(1.5),
            friction: Range::fixed(0.4),
            ..RandomizationParams::default()
        };
        let fixed = MapSet {
            randomization,
            ..default
        };
        for l in map_loads(&fixed, 6).unwrap() {
            assert_eq!((l.load_mass, l.friction), (1.5, 0.4), "{l:?}");
        }
    }
}
