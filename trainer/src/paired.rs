//! Paired comparison of two evaluations on the same maps (two
//! `episodes.csv` files of `towline eval`): per team size, each one's
//! success rate, the maps only one of them finished, and the difference with
//! its 95 % interval.
//!
//! Pairing by map takes the maps' own difficulty out of the comparison (a
//! map both finish, or both fail, says nothing about which is better), so a
//! few points' change on 1,024 maps can be told from noise. The interval is
//! the normal approximation of the mean per-map difference, ±1.96 standard
//! errors.

use std::collections::BTreeMap;

use serde::Serialize;

/// The columns of `episodes.csv` that a comparison reads, in file order.
const COLUMNS: [&str; 12] = [
    "policy",
    "robots",
    "map",
    "seed",
    "end",
    "steps",
    "duration_s",
    "avg_load_speed",
    "heading_cosine",
    "friction",
    "load_mass_kg",
    "pull",
];

/// Why two evaluations cannot be compared.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PairedError {
    /// A file that is not an `episodes.csv`.
    #[error("{file}: line {line}: {problem}")]
    Parse {
        /// The file, as the user named it.
        file: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong, naming the column.
        problem: String,
    },
    /// The asked-for policy label is not in the file.
    #[error("{file}: no episodes of policy {label:?} (it has {available})")]
    NoSuchPolicy {
        /// The file.
        file: String,
        /// The label asked for.
        label: String,
        /// The labels it has, comma-separated.
        available: String,
    },
    /// The two evaluations share no map at any team size.
    #[error("no map in common: {a} and {b} ran different team sizes or seeds")]
    NothingInCommon {
        /// The first file.
        a: String,
        /// The second file.
        b: String,
    },
}

/// How one evaluation episode ended, as far as a comparison needs it.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeEnd {
    /// The policy label of its table (a policy path, or `baseline`).
    pub policy: String,
    /// Team size.
    pub robots: usize,
    /// The map's seed (what pairs two evaluations' episodes).
    pub seed: u64,
    /// Whether it reached the goal.
    pub reached_goal: bool,
}

/// The episodes of an `episodes.csv` (`file` names it in errors). The policy
/// label may itself hold commas: the other columns are read from the right.
pub fn read_episodes(file: &str, text: &str) -> Result<Vec<EpisodeEnd>, PairedError> {
    let err = |line: usize, problem: String| PairedError::Parse {
        file: file.to_string(),
        line,
        problem,
    };
    let mut lines = text.lines();
    let header = lines.next().unwrap_or_default();
    if header.split(',').collect::<Vec<_>>() != COLUMNS {
        return Err(err(
            1,
            format!("the header is not episodes.csv's (expected {})", COLUMNS.join(",")),
        ));
    }
    let mut episodes = Vec::new();
    for (k, line) in lines.enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let number = k + 2;
        let mut right: Vec<&str> = line.rsplitn(COLUMNS.len(), ',').collect();
        right.reverse();
        // The columns in file order; the label is whatever precedes the rest.
        let columns: [&str; COLUMNS.len()] = right
            .try_into()
            .map_err(|short: Vec<&str>| err(number, format!("{} columns, expected {}", short.len(), COLUMNS.len())))?;
        let [policy, robots, _map, seed, end, ..] = columns;
        let robots = robots
            .parse()
            .map_err(|_| err(number, format!("robots: {robots:?} is not a team size")))?;
        let seed = seed
            .parse()
            .map_err(|_| err(number, format!("seed: {seed:?} is not a seed")))?;
        episodes.push(EpisodeEnd {
            policy: policy.to_string(),
            robots,
            seed,
            reached_goal: end == "goal",
        });
    }
    Ok(episodes)
}

/// The policy labels of `episodes` in file order, each once.
pub fn policies(episodes: &[EpisodeEnd]) -> Vec<String> {
    let mut labels: Vec<String> = Vec::new();
    for e in episodes {
        if !labels.contains(&e.policy) {
            labels.push(e.policy.clone());
        }
    }
    labels
}

/// The episodes of one policy: `label`, or by default the evaluated policy
/// (the first label that is not `baseline`; the baseline if it is alone).
pub fn select(file: &str, episodes: &[EpisodeEnd], label: Option<&str>) -> Result<Vec<EpisodeEnd>, PairedError> {
    let labels = policies(episodes);
    let chosen = match label {
        Some(l) => l.to_string(),
        None => labels
            .iter()
            .find(|l| *l != "baseline")
            .or(labels.first())
            .cloned()
            .unwrap_or_default(),
    };
    if !labels.contains(&chosen) {
        return Err(PairedError::NoSuchPolicy {
            file: file.to_string(),
            label: chosen,
            available: if labels.is_empty() {
                "no episodes".into()
            } else {
                labels.join(", ")
            },
        });
    }
    Ok(episodes.iter().filter(|e| e.policy == chosen).cloned().collect())
}

/// One team size's paired comparison of evaluation A with evaluation B.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PairedRow {
    /// Team size.
    pub robots: usize,
    /// Maps both evaluations ran.
    pub maps: usize,
    /// Maps only one of them ran (left out of the comparison).
    pub unpaired: usize,
    /// A's success rate on the paired maps.
    pub success_a: f64,
    /// B's success rate on the paired maps.
    pub success_b: f64,
    /// Paired maps only A finished.
    pub only_a: usize,
    /// Paired maps only B finished.
    pub only_b: usize,
    /// B's success rate minus A's.
    pub difference: f64,
    /// Half-width of the difference's 95 % interval.
    pub interval: f64,
}

impl PairedRow {
    /// From the counts of `maps` paired maps: both finished, only A, only B.
    pub fn from_counts(robots: usize, maps: usize, unpaired: usize, both: usize, only_a: usize, only_b: usize) -> Self {
        let n = maps.max(1) as f64;
        let difference = (only_b as f64 - only_a as f64) / n;
        // Per-map differences are −1 (only A), +1 (only B) or 0.
        let mean_square = (only_a + only_b) as f64 / n;
        let variance = (mean_square - difference * difference).max(0.0) * n / (n - 1.0).max(1.0);
        Self {
            robots,
            maps,
            unpaired,
            success_a: (both + only_a) as f64 / n,
            success_b: (both + only_b) as f64 / n,
            only_a,
            only_b,
            difference,
            interval: 1.96 * (variance / n).sqrt(),
        }
    }

    /// Which way the paired maps point: B or A better beyond the interval,
    /// or a difference inside it.
    pub fn verdict(&self) -> &'static str {
        if self.difference > self.interval {
            "B better"
        } else if -self.difference > self.interval {
            "A better"
        } else {
            "within noise"
        }
    }
}

/// Pairs A's and B's episodes by (team size, seed); one row per team size
/// both ran, smallest first.
pub fn compare(
    (file_a, a): (&str, &[EpisodeEnd]),
    (file_b, b): (&str, &[EpisodeEnd]),
) -> Result<Vec<PairedRow>, PairedError> {
    let by_map = |episodes: &[EpisodeEnd]| -> BTreeMap<usize, BTreeMap<u64, bool>> {
        let mut m: BTreeMap<usize, BTreeMap<u64, bool>> = BTreeMap::new();
        for e in episodes {
            m.entry(e.robots).or_default().insert(e.seed, e.reached_goal);
        }
        m
    };
    let (a, b) = (by_map(a), by_map(b));
    let mut rows = Vec::new();
    for (robots, maps_a) in &a {
        let Some(maps_b) = b.get(robots) else { continue };
        let (mut maps, mut both, mut only_a, mut only_b) = (0, 0, 0, 0);
        for (seed, goal_a) in maps_a {
            let Some(goal_b) = maps_b.get(seed) else { continue };
            maps += 1;
            match (goal_a, goal_b) {
                (true, true) => both += 1,
                (true, false) => only_a += 1,
                (false, true) => only_b += 1,
                (false, false) => {}
            }
        }
        if maps > 0 {
            let unpaired = maps_a.len() + maps_b.len() - 2 * maps;
            rows.push(PairedRow::from_counts(*robots, maps, unpaired, both, only_a, only_b));
        }
    }
    if rows.is_empty() {
        return Err(PairedError::NothingInCommon {
            a: file_a.to_string(),
            b: file_b.to_string(),
        });
    }
    Ok(rows)
}

/// The comparison as a markdown table, A and B named by `label_a` and
/// `label_b`.
pub fn markdown(rows: &[PairedRow], label_a: &str, label_b: &str) -> String {
    let pct = |x: f64| format!("{:.2} %", 100.0 * x);
    let mut s = format!(
        "Paired on the same maps. A: `{label_a}`. B: `{label_b}`. \
         B − A in points with its 95 % interval.\n\n\
         | robots | maps | A | B | only A | only B | B − A | 95 % interval | verdict |\n\
         |---|---|---|---|---|---|---|---|---|\n"
    );
    for r in rows {
        s += &format!(
            "| {} | {}{} | {} | {} | {} | {} | {:+.1} | ±{:.1} | {} |\n",
            r.robots,
            r.maps,
            if r.unpaired > 0 {
                format!(" ({} unpaired)", r.unpaired)
            } else {
                String::new()
            },
            pct(r.success_a),
            pct(r.success_b),
            r.only_a,
            r.only_b,
            100.0 * r.difference,
            100.0 * r.interval,
            r.verdict()
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str =
        "policy,robots,map,seed,end,steps,duration_s,avg_load_speed,heading_cosine,friction,load_mass_kg,pull\n";

    fn line(policy: &str, robots: usize, seed: u64, end: &str) -> String {
        format!("{policy},{robots},0,{seed},{end},10,1.00,0.1,1.0,0.5,1.0,0.4\n")
    }

    #[test]
    fn counts_give_the_difference_and_its_interval() {
        // 1,024 maps: 131 only A, 83 only B (the 16.95 M against the 9.41 M actor).
        let r = PairedRow::from_counts(1, 1024, 0, 446, 131, 83);
        assert!((r.difference - (-48.0 / 1024.0)).abs() < 1e-12);
        assert!((r.success_a - 577.0 / 1024.0).abs() < 1e-12);
        assert!((r.success_b - 529.0 / 1024.0).abs() < 1e-12);
        // sd² = (214/1024 − d²)·1024/1023; interval = 1.96·sd/√1024.
        let d = -48.0 / 1024.0;
        let expected = 1.96 * ((214.0 / 1024.0 - d * d) * 1024.0 / 1023.0 / 1024.0_f64).sqrt();
        assert!((r.interval - expected).abs() < 1e-12, "{}", r.interval);
        assert!((r.interval - 0.0277).abs() < 0.0005, "{}", r.interval);
        assert_eq!(r.verdict(), "A better");
        assert_eq!(
            PairedRow::from_counts(3, 1024, 0, 300, 89, 107).verdict(),
            "within noise"
        );
        assert_eq!(PairedRow::from_counts(3, 100, 0, 10, 0, 20).verdict(), "B better");
        // Identical evaluations: no difference, no interval.
        let same = PairedRow::from_counts(2, 10, 0, 4, 0, 0);
        assert_eq!((same.difference, same.interval), (0.0, 0.0));
    }

    #[test]
    fn episodes_pair_by_team_size_and_seed() {
        let a = HEADER.to_string()
            + &line("a.onnx", 1, 10, "goal")
            + &line("a.onnx", 1, 11, "timeout")
            + &line("a.onnx", 1, 12, "goal")
            + &line("a.onnx", 1, 13, "goal")
            + &line("baseline", 1, 10, "timeout")
            + &line("a.onnx", 4, 10, "goal");
        // B ran seeds 11–14 at 1 robot and nothing at 4: seed 10 and 14 are unpaired.
        let b = HEADER.to_string()
            + &line("dir,with,commas/b.onnx", 1, 11, "goal")
            + &line("dir,with,commas/b.onnx", 1, 12, "collision:robot-wall")
            + &line("dir,with,commas/b.onnx", 1, 13, "goal")
            + &line("dir,with,commas/b.onnx", 1, 14, "goal");
        let a = select("a", &read_episodes("a", &a).expect("a"), None).expect("select a");
        assert_eq!(a.len(), 5);
        let b_all = read_episodes("b", &b).expect("b");
        assert_eq!(policies(&b_all), ["dir,with,commas/b.onnx"]);
        let rows = compare(("a", &a), ("b", &b_all)).expect("compare");
        assert_eq!(rows.len(), 1);
        let r = &rows[0];
        assert_eq!((r.robots, r.maps, r.unpaired, r.only_a, r.only_b), (1, 3, 2, 1, 1));
        assert_eq!(r.difference, 0.0);
        let md = markdown(&rows, "a.onnx", "b.onnx");
        assert!(
            md.contains("| 1 | 3 (2 unpaired) | 66.67 % | 66.67 % | 1 | 1 | +0.0 |"),
            "{md}"
        );
    }

    #[test]
    fn bad_files_and_labels_are_errors_naming_what() {
        let e = read_episodes("x.csv", "a,b\n1,2\n").expect_err("header");
        assert!(matches!(e, PairedError::Parse { line: 1, .. }), "{e}");
        let e = read_episodes("x.csv", &(HEADER.to_string() + "p,1,0,10\n")).expect_err("short");
        assert_eq!(e.to_string(), "x.csv: line 2: 4 columns, expected 12");
        let e = read_episodes(
            "x.csv",
            &(HEADER.to_string() + &line("p", 1, 10, "goal").replace(",10,", ",ten,")),
        )
        .expect_err("seed");
        assert_eq!(e.to_string(), "x.csv: line 2: seed: \"ten\" is not a seed");
        let episodes = read_episodes("x.csv", &(HEADER.to_string() + &line("p", 1, 10, "goal"))).expect("ok");
        let e = select("x.csv", &episodes, Some("q")).expect_err("label");
        assert_eq!(e.to_string(), "x.csv: no episodes of policy \"q\" (it has p)");
        let other = read_episodes("y.csv", &(HEADER.to_string() + &line("p", 2, 10, "goal"))).expect("ok");
        let e = compare(("x.csv", &episodes), ("y.csv", &other)).expect_err("disjoint");
        assert!(matches!(e, PairedError::NothingInCommon { .. }), "{e}");
    }
}
