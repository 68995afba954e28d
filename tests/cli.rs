//! The command line: render, demo, and errors that name the file and field.

use crate::util::{fresh_dir, text, towline};

#[test]
fn render_writes_svg_and_png_scenes() {
    let dir = fresh_dir("render");
    let out = towline(
        &dir,
        &[
            "render",
            "--scenario",
            "u-turn",
            "--robots",
            "12",
            "--seed",
            "3",
            "--out",
            "scene.svg",
        ],
    );
    assert!(out.status.success(), "{:?}", text(&out));
    let svg = std::fs::read_to_string(dir.join("scene.svg")).expect("svg written");
    assert!(svg.starts_with("<svg"), "not an SVG");
    // 4 walls + 1 obstacle + load + 12 robots (body, notch) + star shapes: many polygons.
    assert!(
        svg.matches("<polygon").count() >= 4 + 1 + 1 + 2 * 12 + 2,
        "too few shapes"
    );
    let out = towline(&dir, &["render", "--scenario", "narrow-gap", "--out", "scene.png"]);
    assert!(out.status.success(), "{:?}", text(&out));
    let png = std::fs::read(dir.join("scene.png")).expect("png written");
    assert_eq!(&png[1..4], b"PNG");
    assert!(!dir.join("scene.tmp.png").exists(), "temporary file left behind");
}

#[test]
fn a_demo_whose_agents_all_fail_ends_with_their_error_instead_of_waiting() {
    let dir = fresh_dir("demo-bad-policy");
    let out = towline(
        &dir,
        &[
            "demo",
            "--fast",
            "--robots",
            "2",
            "--policy",
            "missing.onnx",
            "--out",
            "demo",
        ],
    );
    let (stdout, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(1), "{stdout}\n{stderr}");
    assert!(stderr.contains("--policy: missing.onnx"), "{stderr}");
    assert!(
        stderr.contains(
            "every agent process exited before the episode ended (robot 0: exit status: 1, robot 1: exit status: 1)"
        ),
        "{stderr}"
    );
}

#[test]
fn demo_runs_an_episode_and_writes_its_pictures() {
    let dir = fresh_dir("demo");
    let out = towline(&dir, &["demo", "--fast", "--grids", "--out", "demo"]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("spawned 4 agent processes"), "{stdout}");
    // By default: the shipped policy, behind the shield.
    assert!(
        stdout.contains("stage4-policy/actor.onnx behind the safety shield"),
        "{stdout}"
    );
    assert!(stdout.contains("outcome: success (END_CAUSE_GOAL)"), "{stdout}");
    let replay = towline(&dir, &["replay", "demo/ep-1.jsonl"]);
    assert!(
        text(&replay).0.contains("ticks reproduced exactly"),
        "{:?}",
        text(&replay)
    );
    let pic = towline(&dir, &["render", "--replay", "demo/ep-1.jsonl", "--out", "again.svg"]);
    assert!(pic.status.success(), "{:?}", text(&pic));
    for f in ["trajectory.svg", "trajectory.png", "grids.png", "ep-1.jsonl"] {
        assert!(
            dir.join("demo")
                .join(f)
                .metadata()
                .map(|m| m.len() > 1000)
                .unwrap_or(false),
            "{f} missing"
        );
    }
}

#[test]
fn a_real_time_demo_reports_how_late_its_ticks_ran() {
    let dir = fresh_dir("demo-real-time");
    // One robot for 3 s of real time: removing it ends the episode.
    let out = towline(
        &dir,
        &[
            "demo",
            "--robots",
            "1",
            "--policy",
            "baseline",
            "--no-http",
            "--event",
            "remove:0@3",
            "--out",
            "rt",
        ],
    );
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    let line = stdout
        .lines()
        .find(|l| l.starts_with("tick lateness (real time, "))
        .unwrap_or_else(|| panic!("no lateness line in\n{stdout}"));
    // "tick lateness (real time, N ticks): p50 A ms, p99 B ms, max C ms"
    let numbers: Vec<f64> = line.split_whitespace().filter_map(|w| w.parse().ok()).collect();
    let [ticks, p50, p99, max] = numbers[..] else {
        panic!("{line}");
    };
    // 3 s at 10 Hz, less the warm-up ticks the server leaves out.
    assert!((10.0..=31.0).contains(&ticks), "{line}");
    assert!(p50 <= p99 && p99 <= max, "{line}");
    assert!(p50 < 100.0, "{line}");
}

#[test]
fn malformed_scenario_file_fails_naming_file_field_and_problem() {
    let dir = fresh_dir("bad-scenario");
    std::fs::write(
        dir.join("bad.json"),
        r#"{"name": "bad", "arena": {"width": 10, "height": 10}, "obstacles": [{"x": 3, "y": 3, "length": 1, "width": "wide"}]}"#,
    )
    .expect("write");
    let out = towline(&dir, &["render", "--scenario", "bad.json", "--out", "x.svg"]);
    assert_eq!(out.status.code(), Some(1));
    let (_, stderr) = text(&out);
    assert!(
        stderr.contains("bad.json: obstacles[0].width: invalid type: string \"wide\""),
        "{stderr}"
    );
    assert!(!dir.join("x.svg").exists());
}

#[test]
fn bad_usage_exits_2() {
    let dir = fresh_dir("usage");
    let out = towline(&dir, &["render", "--robots", "many"]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn unknown_picture_extension_is_a_clear_error() {
    let dir = fresh_dir("ext");
    let out = towline(&dir, &["render", "--out", "scene.gif"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(text(&out)
        .1
        .contains("scene.gif: picture files must end in .svg or .png"));
}

#[test]
fn randomization_file_is_used_and_its_errors_name_the_field() {
    let dir = fresh_dir("randomization");
    std::fs::write(
        dir.join("fixed.json"),
        r#"{"load_mass": {"lo": 1.0, "hi": 1.0}, "obs_noise": {"lo": 0, "hi": 0}}"#,
    )
    .expect("write");
    let out = towline(&dir, &["render", "--randomization", "fixed.json", "--out", "s.svg"]);
    assert!(out.status.success(), "{:?}", text(&out));
    std::fs::write(dir.join("bad.json"), r#"{"friction": {"lo": 0.9, "hi": 0.1}}"#).expect("write");
    let out = towline(&dir, &["render", "--randomization", "bad.json", "--out", "s.svg"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        text(&out).1.contains("bad.json: friction: lo 0.9 is above hi 0.1"),
        "{:?}",
        text(&out)
    );
    std::fs::write(dir.join("typo.json"), r#"{"frictoin": {"lo": 0.4, "hi": 0.5}}"#).expect("write");
    let out = towline(&dir, &["render", "--randomization", "typo.json", "--out", "s.svg"]);
    assert!(
        text(&out).1.contains("typo.json: frictoin: unknown field `frictoin`"),
        "{:?}",
        text(&out)
    );
}

#[test]
fn curves_are_drawn_from_a_progress_csv_with_labels() {
    let dir = fresh_dir("curves");
    let header = "update,agent_steps,charts/success_rate,episodes,charts/episode_length,charts/reward,losses/policy_loss,losses/value_loss,losses/entropy,losses/approx_kl,charts/sps,time/env_s,time/learn_s";
    let rows: Vec<String> = (1..=20)
        .map(|k| {
            format!(
                "{k},{},{},5,30,0.01,-0.01,0.5,3.2,0.01,100,1,10",
                k * 1600,
                k as f32 / 40.0
            )
        })
        .collect();
    std::fs::write(dir.join("progress.csv"), format!("{header}\n{}\n", rows.join("\n"))).expect("csv");
    let out = towline(&dir, &["curves", ".", "--out", "c.svg"]);
    assert!(out.status.success(), "{:?}", text(&out));
    let svg = std::fs::read_to_string(dir.join("c.svg")).expect("svg");
    assert!(
        svg.contains("success rate") && svg.contains("agent-steps"),
        "labels missing"
    );
    let out = towline(&dir, &["curves", "."]);
    assert!(out.status.success(), "{:?}", text(&out));
    assert_eq!(&std::fs::read(dir.join("curves.png")).expect("png")[1..4], b"PNG");
    // Two arms of an experiment in one picture, each labelled by its folder.
    for arm in ["control", "treatment"] {
        std::fs::create_dir_all(dir.join(arm)).expect("arm");
        std::fs::copy(dir.join("progress.csv"), dir.join(arm).join("progress.csv")).expect("copy");
    }
    let out = towline(&dir, &["curves", "control", "treatment", "--out", "arms.svg"]);
    assert!(out.status.success(), "{:?}", text(&out));
    let svg = std::fs::read_to_string(dir.join("arms.svg")).expect("svg");
    assert!(
        svg.contains("control (mean of 50 updates)") && svg.contains("treatment (mean of 50 updates)"),
        "arm labels missing"
    );
    assert!(
        !svg.contains("per update"),
        "an experiment's picture shows the arms' means only"
    );
}

#[test]
fn a_trained_checkpoint_is_evaluated_like_the_baseline() {
    let dir = fresh_dir("train-eval");
    std::fs::write(
        dir.join("tiny.json"),
        r#"{"envs": 2, "rollout_steps": 10, "chunk_len": 5, "ppo_epochs": 1, "force_limit": "traction"}"#,
    )
    .expect("config");
    let out = towline(
        &dir,
        &["train", "--out", "run", "--config", "tiny.json", "--updates", "1"],
    );
    assert!(out.status.success(), "{:?}", text(&out));
    assert!(
        text(&out).0.contains("stopped after 1 updates, 20 agent-steps"),
        "{:?}",
        text(&out)
    );
    for f in [
        "config.json",
        "progress.csv",
        "checkpoint.json",
        "checkpoint.safetensors",
        "curves.png",
    ] {
        assert!(dir.join("run").join(f).exists(), "{f} missing");
    }
    // Stopped before its first update, a run saves its start and exits 0.
    let none = towline(
        &dir,
        &["train", "--out", "run0", "--config", "tiny.json", "--updates", "0"],
    );
    assert!(none.status.success(), "{:?}", text(&none));
    assert!(
        text(&none).0.contains("stopped after 0 updates, 0 agent-steps"),
        "{:?}",
        text(&none)
    );
    assert!(dir.join("run0/checkpoint.json").exists() && !dir.join("run0/curves.png").exists());
    let out = towline(
        &dir,
        &["eval", "--policy", "run", "--robots", "1", "--maps", "3", "--out", "ev"],
    );
    assert!(out.status.success(), "{:?}", text(&out));
    let table: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("ev/table.json")).expect("json")).expect("parse");
    assert_eq!(table["rows"][0]["maps"], 3);
    let rate = table["rows"][0]["success_rate"].as_f64().expect("rate");
    assert!((0.0..=1.0).contains(&rate));
    // Success by pull puts each of the 3 maps in one of the 4 bins.
    let bins = table["rows"][0]["success_by_pull"].as_array().expect("bins");
    assert_eq!(bins.len(), 4);
    let binned: u64 = bins.iter().map(|b| b["maps"].as_u64().expect("maps")).sum();
    assert_eq!(binned, 3);
    // The baseline ran on the same maps, side by side, and the chart is drawn.
    assert_eq!(table["baseline"][0]["maps"], 3);
    assert!(dir.join("ev/table.png").exists());
    assert!(std::fs::read_to_string(dir.join("ev/table.md"))
        .expect("md")
        .contains("the baseline controller"));
    assert!(std::fs::read_to_string(dir.join("ev/table.md"))
        .expect("md")
        .contains("| robots | pull 0.0–0.4 |"));
    // The exported model runs through ONNX Runtime, as the agents run it.
    // (Its outputs equal candle's within 1e-5, but episodes are chaotic:
    // the tables need not be identical.)
    let out = towline(
        &dir,
        &[
            "eval",
            "--policy",
            "run/actor.onnx",
            "--robots",
            "1",
            "--maps",
            "3",
            "--out",
            "ev-onnx",
        ],
    );
    assert!(out.status.success(), "{:?}", text(&out));
    let onnx: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("ev-onnx/table.json")).expect("json")).expect("parse");
    assert_eq!(onnx["rows"][0]["maps"], 3);
    // The same maps: the deterministic baseline scores the same both times.
    assert_eq!(onnx["baseline"], table["baseline"]);
    // Shipping the run writes the model, its table and a card that says
    // how it was trained, how it was evaluated (under the physics it
    // trained in; commands sampled) and whether it meets the floor.
    let out = towline(
        &dir,
        &[
            "ship", "--run", "run", "--out", "shipped", "--robots", "1", "--maps", "2", "--sample",
        ],
    );
    assert!(out.status.success(), "{:?}", text(&out));
    let card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("shipped/card.json")).expect("card")).expect("parse");
    assert_eq!(card["model"], "actor.onnx");
    assert_eq!(card["training"]["progress"]["agent_steps"], 20);
    assert_eq!(card["training"]["config"]["envs"], 2);
    assert_eq!(card["evaluation"]["rows"][0]["maps"], 2);
    assert_eq!(card["evaluation"]["baseline"][0]["maps"], 2);
    assert_eq!(card["evaluation"]["paper_success"][0], 0.8098);
    assert_eq!(card["evaluation"]["force_limit"], "traction");
    assert_eq!(card["evaluation"]["execution"], "sampled");
    let shipped_table: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("shipped/table.json")).expect("table")).expect("parse");
    assert_eq!(shipped_table["sampled"], true);
    assert_eq!(shipped_table["force_limit"], "traction");
    let rate = card["evaluation"]["rows"][0]["success_rate"].as_f64().expect("rate");
    assert_eq!(card["meets_floor"], rate >= 0.6);
    for f in ["actor.onnx", "table.md", "table.json", "table.png"] {
        assert!(dir.join("shipped").join(f).exists(), "{f} missing");
    }
    let out = towline(
        &dir,
        &["eval", "--policy", "missing.onnx", "--robots", "1", "--maps", "1"],
    );
    assert_eq!(out.status.code(), Some(1));
    assert!(text(&out).1.contains("--policy: missing.onnx"), "{:?}", text(&out));
    // A typo in the config is refused, naming the field.
    std::fs::write(dir.join("typo.json"), r#"{"env": 2}"#).expect("config");
    let out = towline(
        &dir,
        &["train", "--out", "run2", "--config", "typo.json", "--updates", "1"],
    );
    assert_eq!(out.status.code(), Some(1));
    assert!(
        text(&out).1.contains("typo.json: env: unknown field `env`"),
        "{:?}",
        text(&out)
    );
}

/// The shipped stage-1 policy's actor.
const STAGE1_ACTOR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/models/stage1-policy/actor.onnx");

#[test]
fn onnx_runtime_fetched_by_several_processes_at_once_works_for_all() {
    // A fresh cache, and three processes that each need ONNX Runtime first
    // (as parallel tests and a demo's agents do on a fresh machine).
    let dir = fresh_dir("ort-fetch");
    let policy = STAGE1_ACTOR;
    let children: Vec<_> = (0..3)
        .map(|k| {
            std::process::Command::new(env!("CARGO_BIN_EXE_towline"))
                .args([
                    "eval",
                    "--policy",
                    policy,
                    "--robots",
                    "1",
                    "--maps",
                    "1",
                    "--no-baseline",
                ])
                .args(["--out", &format!("out{k}")])
                .env("XDG_CACHE_HOME", dir.join("cache"))
                .env_remove("ORT_DYLIB_PATH")
                .current_dir(&dir)
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .expect("spawn towline eval")
        })
        .collect();
    for child in children {
        let out = child.wait_with_output().expect("wait");
        assert!(out.status.success(), "{:?}", text(&out));
    }
    let cached: Vec<String> = std::fs::read_dir(dir.join("cache/towline/onnxruntime-1.31.1"))
        .expect("cache dir")
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .collect();
    // One library and no temporaries left behind.
    assert_eq!(cached, vec!["libonnxruntime.so.1.31.1".to_string()], "{cached:?}");
}

#[test]
fn a_sampled_demo_repeats_and_is_not_the_mean() {
    let dir = fresh_dir("demo-sampled");
    let demo = |extra: &[&str], out: &str| -> String {
        let mut args = vec![
            "demo",
            "--fast",
            "--robots",
            "2",
            "--seed",
            "7",
            "--policy",
            STAGE1_ACTOR,
            "--out",
            out,
        ];
        args.extend_from_slice(extra);
        let run = towline(&dir, &args);
        assert!(run.status.success(), "{:?}", text(&run));
        std::fs::read_to_string(dir.join(out).join("ep-1.jsonl")).expect("replay")
    };
    // The replay records every command: the same seed draws the same ones.
    let sampled = demo(&["--sample"], "a");
    assert!(sampled.lines().count() > 2, "the episode ran some ticks");
    assert_eq!(sampled, demo(&["--sample"], "b"), "a sampled demo repeats");
    assert_ne!(sampled, demo(&[], "mean"), "sampled commands are not the mean's");
    // A policy trained under another robot model runs under it: the
    // replay's episode config records the force limit.
    let header = |replay: &str| -> serde_json::Value {
        let first = replay.lines().next().expect("header line");
        serde_json::from_str::<serde_json::Value>(first).expect("json")["config"]["sim"]["force_limit"].clone()
    };
    assert_eq!(header(&demo(&[], "default-physics")), "body-axes");
    assert_eq!(header(&demo(&["--force-limit", "traction"], "traction")), "traction");
    // The baseline has no Gaussian to sample.
    let run = towline(
        &dir,
        &[
            "demo", "--fast", "--policy", "baseline", "--sample", "--out", "baseline",
        ],
    );
    assert_eq!(run.status.code(), Some(1));
    assert!(text(&run).1.contains("--sample: the baseline"), "{:?}", text(&run));
}

#[test]
fn decentralized_eval_gives_the_in_process_table() {
    let dir = fresh_dir("eval-decentralized");
    let policy = STAGE1_ACTOR;
    let table = |extra: &[&str], out: &str| -> serde_json::Value {
        let mut args = vec![
            "eval", "--policy", policy, "--robots", "1,2", "--maps", "3", "--out", out,
        ];
        args.extend_from_slice(extra);
        let run = towline(&dir, &args);
        assert!(run.status.success(), "{:?}", text(&run));
        serde_json::from_str(&std::fs::read_to_string(dir.join(out).join("table.json")).expect("json")).expect("parse")
    };
    let local = table(&[], "local");
    let deployed = table(&["--decentralized"], "deployed");
    // Agent processes over gRPC in lockstep reproduce the in-process
    // episodes exactly: every mean and sd to the last bit, for the trained
    // policy and for the baseline.
    assert_eq!(local["rows"], deployed["rows"]);
    assert_eq!(local["baseline"], deployed["baseline"]);
    assert_eq!(deployed["rows"][1]["maps"], 3);
    let speeds: f64 = (0..2)
        .map(|i| local["rows"][i]["load_speed"]["mean"].as_f64().expect("speed"))
        .sum();
    assert!(speeds > 0.0, "some episode succeeded, so the comparison has content");
    assert!(std::fs::read_to_string(dir.join("deployed/table.md"))
        .expect("md")
        .contains("one agent process per robot over gRPC"));
    // Commands sampled from the Gaussian (the paper's execution): agents
    // given their robots' seeds repeat the in-process episodes too, and
    // the episodes are not the mean's.
    let sampled = table(&["--sample", "--no-baseline"], "sampled");
    let sampled_deployed = table(&["--sample", "--no-baseline", "--decentralized"], "sampled-deployed");
    assert_eq!(sampled["rows"], sampled_deployed["rows"]);
    assert_eq!(sampled["sampled"], true);
    let episodes = |out: &str| -> Vec<String> {
        std::fs::read_to_string(dir.join(out).join("episodes.csv"))
            .expect("csv")
            .lines()
            .skip(1)
            .filter(|l| !l.starts_with("baseline,"))
            .map(|l| l.split(',').skip(1).take(6).collect::<Vec<_>>().join(","))
            .collect()
    };
    assert_eq!(episodes("sampled"), episodes("sampled-deployed"));
    assert_eq!(episodes("sampled").len(), 6);
    assert_ne!(
        episodes("sampled"),
        episodes("local"),
        "sampling changes what the robots do"
    );
    // A temperature widens the draws: the agents given it repeat the
    // in-process episodes, which are neither temperature 1's nor the mean's.
    let hot = table(&["--sample", "--sample-temperature", "2", "--no-baseline"], "hot");
    let hot_deployed = table(
        &[
            "--sample",
            "--sample-temperature",
            "2",
            "--no-baseline",
            "--decentralized",
        ],
        "hot-deployed",
    );
    assert_eq!(hot["rows"], hot_deployed["rows"]);
    assert_eq!(episodes("hot"), episodes("hot-deployed"));
    assert_eq!(hot["sample_temperature"], 2.0);
    assert_eq!(sampled["sample_temperature"], 1.0);
    assert_ne!(
        episodes("hot"),
        episodes("sampled"),
        "twice the std changes the commands"
    );
    assert!(std::fs::read_to_string(dir.join("hot/table.md"))
        .expect("md")
        .contains("every std × 2"));
    for bad in [
        &["--sample-temperature", "2"][..],
        &["--sample", "--sample-temperature", "0"],
    ] {
        let mut args = vec!["eval", "--policy", policy, "--maps", "1"];
        args.extend_from_slice(bad);
        let run = towline(&dir, &args);
        assert_eq!(run.status.code(), Some(1), "{bad:?}");
        assert!(
            text(&run).1.contains("--sample-temperature"),
            "{bad:?}: {:?}",
            text(&run)
        );
    }
    // Behind the safety shield (the shipped deployment form), policy and
    // baseline alike: agent processes run with `--shield` and repeat the
    // in-process episodes; the table names the shield and its settings.
    let shielded = table(&["--shield"], "shielded");
    let shielded_deployed = table(&["--shield", "--decentralized"], "shielded-deployed");
    assert_eq!(shielded["rows"], shielded_deployed["rows"]);
    assert_eq!(shielded["baseline"], shielded_deployed["baseline"]);
    let margin = shielded["shield"]["margin"].as_f64().expect("shield margin");
    assert!((margin - 0.12).abs() < 1e-6, "margin {margin}");
    assert_eq!(local["shield"], serde_json::Value::Null);
    assert!(std::fs::read_to_string(dir.join("shielded/table.md"))
        .expect("md")
        .contains("behind the safety shield"));
    assert_ne!(
        episodes("shielded"),
        episodes("local"),
        "the shield changes what the robots do"
    );
    // The former physics (the force's norm limited) through both paths:
    // the same table again, named in it, and other episodes.
    let norm = table(&["--force-limit", "norm", "--no-baseline"], "norm");
    let norm_deployed = table(
        &["--force-limit", "norm", "--no-baseline", "--decentralized"],
        "norm-deployed",
    );
    assert_eq!(norm["rows"], norm_deployed["rows"]);
    assert_eq!(
        (local["force_limit"].as_str(), norm["force_limit"].as_str()),
        (Some("body-axes"), Some("norm"))
    );
    assert!(std::fs::read_to_string(dir.join("norm/table.md"))
        .expect("md")
        .contains("force limit: `norm`"));
    assert_ne!(
        episodes("norm"),
        episodes("local"),
        "the force limit changes what happens"
    );
    let run = towline(&dir, &["eval", "--force-limit", "sideways", "--maps", "1"]);
    assert_eq!(run.status.code(), Some(2));
    assert!(text(&run).1.contains("--force-limit"), "{:?}", text(&run));
    // The baseline has no Gaussian to sample.
    let run = towline(&dir, &["eval", "--policy", "baseline", "--sample", "--maps", "1"]);
    assert_eq!(run.status.code(), Some(1));
    assert!(text(&run).1.contains("--sample"), "{:?}", text(&run));
    // A run folder is not something an agent process can load.
    let run = towline(&dir, &["eval", "--decentralized", "--policy", ".", "--maps", "1"]);
    assert_eq!(run.status.code(), Some(1));
    assert!(text(&run).1.contains("--decentralized"), "{:?}", text(&run));
}

#[test]
fn eval_runs_the_maps_a_user_picks_by_first_seed_and_randomization() {
    let dir = fresh_dir("eval-maps");
    std::fs::write(
        dir.join("heavy.json"),
        r#"{"load_mass": {"lo": 2.5, "hi": 2.5}, "friction": {"lo": 0.5, "hi": 0.5}}"#,
    )
    .expect("write");
    let episodes = |extra: &[&str], out: &str| -> Vec<Vec<String>> {
        let mut args = vec!["eval", "--robots", "2", "--maps", "3", "--out", out];
        args.extend_from_slice(extra);
        let run = towline(&dir, &args);
        assert!(run.status.success(), "{:?}", text(&run));
        std::fs::read_to_string(dir.join(out).join("episodes.csv"))
            .expect("csv")
            .lines()
            .skip(1)
            .map(|l| l.split(',').map(str::to_string).collect())
            .collect()
    };
    let seeds = |rows: &[Vec<String>]| rows.iter().map(|r| r[3].clone()).collect::<Vec<_>>();
    let default = episodes(&[], "default");
    assert_eq!(seeds(&default), ["1099511627776", "1099511627777", "1099511627778"]);
    // Seeds from 5: map 0 is seed 5, and decentralized agents play the same maps.
    let picked = episodes(&["--first-seed", "5", "--randomization", "heavy.json"], "picked");
    assert_eq!(seeds(&picked), ["5", "6", "7"]);
    for row in &picked {
        assert_eq!((row[9].as_str(), row[10].as_str()), ("0.500", "2.500"), "{row:?}");
    }
    let deployed = episodes(
        &["--first-seed", "5", "--randomization", "heavy.json", "--decentralized"],
        "picked-deployed",
    );
    assert_eq!(picked, deployed);
    let md = std::fs::read_to_string(dir.join("picked/table.md")).expect("md");
    assert!(
        md.contains("seeds from 5") && md.contains("randomization from `heavy.json`"),
        "{md}"
    );
    // A file that is not a randomization is an error naming the flag.
    std::fs::write(dir.join("bad.json"), r#"{"load_mass": "heavy"}"#).expect("write");
    let run = towline(&dir, &["eval", "--randomization", "bad.json", "--maps", "1"]);
    assert_eq!(run.status.code(), Some(1));
    assert!(text(&run).1.contains("--randomization"), "{:?}", text(&run));
}

#[test]
fn eval_draws_the_first_failed_maps_as_they_ended() {
    let dir = fresh_dir("eval-pictures");
    let run = towline(
        &dir,
        &["eval", "--robots", "1", "--maps", "6", "--pictures", "2", "--out", "ev"],
    );
    assert!(run.status.success(), "{:?}", text(&run));
    // The pictures' names are the first two maps episodes.csv says failed,
    // each with how it ended: the rerun repeats the episode.
    let expected: Vec<String> = std::fs::read_to_string(dir.join("ev/episodes.csv"))
        .expect("csv")
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|r| r[4] != "goal")
        .take(2)
        .map(|r| format!("1robots-map{}-{}.png", r[2], r[4].replace(':', "-")))
        .collect();
    assert_eq!(expected.len(), 2, "the baseline fails at least two of these six maps");
    let mut drawn: Vec<String> = std::fs::read_dir(dir.join("ev/failures"))
        .expect("failures folder")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    drawn.sort_by_key(|name| expected.iter().position(|e| e == name));
    assert_eq!(drawn, expected);
    let png = std::fs::read(dir.join("ev/failures").join(&expected[0])).expect("png");
    assert_eq!(&png[1..4], b"PNG");
    assert!(
        png.len() > 5_000,
        "a drawn map, not an empty canvas: {} bytes",
        png.len()
    );
    // The centralized planner is not rerun: refused by name.
    let run = towline(
        &dir,
        &["eval", "--policy", "centralized", "--pictures", "1", "--maps", "1"],
    );
    assert_eq!(run.status.code(), Some(1));
    assert!(text(&run).1.contains("--pictures"), "{:?}", text(&run));
}

#[test]
fn a_demo_the_scenario_cannot_host_says_what_is_wrong_in_plain_words() {
    let dir = fresh_dir("demo-too-many");
    let run = towline(
        &dir,
        &[
            "demo",
            "--fast",
            "--no-http",
            "--scenario",
            "narrow-gap",
            "--robots",
            "5",
        ],
    );
    assert_eq!(run.status.code(), Some(1));
    let err = text(&run).1;
    assert!(
        err.contains("creating the episode: robots: 5 asked but scenario narrow-gap has room for at most 4"),
        "{err}"
    );
    assert!(!err.contains("code:"), "the gRPC wrapper leaks: {err}");
}

#[test]
fn the_centralized_planner_drives_every_seat_of_a_demo_and_is_labelled_as_such() {
    let dir = fresh_dir("demo-centralized");
    let out = towline(
        &dir,
        &[
            "demo",
            "--policy",
            "centralized",
            "--scenario",
            "open",
            "--robots",
            "2",
            "--seed",
            "3",
            "--no-http",
            "--out",
            "demo",
        ],
    );
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("centralized, NOT decentralized"), "{stdout}");
    assert!(stdout.contains("the centralized planner holds all 2 seats"), "{stdout}");
    assert!(!stdout.contains("spawned"), "no agent processes: {stdout}");
    assert!(stdout.contains("lockstep"), "{stdout}");
    assert!(stdout.contains("outcome: success (END_CAUSE_GOAL)"), "{stdout}");
    // What it cannot do is refused by name.
    let sampled = towline(&dir, &["demo", "--policy", "centralized", "--sample", "--no-http"]);
    assert_eq!(sampled.status.code(), Some(1));
    assert!(text(&sampled).1.contains("--sample"), "{:?}", text(&sampled));
}

#[test]
fn the_centralized_planner_is_evaluated_on_the_same_maps_and_refuses_what_it_cannot_do() {
    let dir = fresh_dir("eval-centralized");
    std::fs::write(dir.join("mppi.json"), r#"{"samples": 8, "horizon": 10}"#).expect("write");
    let run = towline(
        &dir,
        &[
            "eval",
            "--policy",
            "centralized:mppi.json",
            "--scenario",
            "open",
            "--robots",
            "1",
            "--maps",
            "2",
            "--out",
            "c",
        ],
    );
    assert!(run.status.success(), "{:?}", text(&run));
    let md = std::fs::read_to_string(dir.join("c/table.md")).expect("md");
    assert!(
        md.contains("MPPI 8 samples × 1 iteration(s) × 10 steps; centralized, not decentralized"),
        "{md}"
    );
    assert!(md.contains("the baseline controller on the same maps"), "{md}");
    let csv = std::fs::read_to_string(dir.join("c/episodes.csv")).expect("csv");
    assert_eq!(
        csv.lines()
            .filter(|l| l.starts_with("centralized:mppi.json,1,"))
            .count(),
        2,
        "{csv}"
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("c/table.json")).expect("json")).expect("parse");
    assert_eq!(json["centralized"]["samples"], 8);
    for flag in ["--shield", "--sample", "--decentralized"] {
        let run = towline(&dir, &["eval", "--policy", "centralized", "--maps", "1", flag]);
        assert_eq!(run.status.code(), Some(1), "{flag}");
        assert!(text(&run).1.contains(flag), "{flag}: {:?}", text(&run));
    }
    std::fs::write(dir.join("bad.json"), r#"{"samples": 0}"#).expect("write");
    let run = towline(&dir, &["eval", "--policy", "centralized:bad.json", "--maps", "1"]);
    assert_eq!(run.status.code(), Some(1));
    assert!(text(&run).1.contains("samples: must be positive"), "{:?}", text(&run));
}

#[test]
fn compare_pairs_two_evaluations_on_their_maps_and_refuses_disjoint_ones() {
    let dir = fresh_dir("compare");
    let eval = |out: &str, first_seed: &str| {
        let args = [
            "eval",
            "--policy",
            STAGE1_ACTOR,
            "--robots",
            "1,2",
            "--maps",
            "6",
            "--first-seed",
            first_seed,
            "--out",
            out,
        ];
        let run = towline(&dir, &args);
        assert!(run.status.success(), "{:?}", text(&run));
    };
    eval("ev", "1000");
    // The shipped stage-1 actor (B) against the baseline (A) of the same table.
    let run = towline(
        &dir,
        &[
            "compare",
            "ev",
            "ev/episodes.csv",
            "--policy-a",
            "baseline",
            "--out",
            "cmp",
        ],
    );
    assert!(run.status.success(), "{:?}", text(&run));
    let csv = std::fs::read_to_string(dir.join("ev/episodes.csv")).expect("csv");
    // Goal or not per (policy is baseline, robots, seed), counted here from the CSV itself.
    let mut goal = std::collections::BTreeMap::new();
    for l in csv.lines().skip(1) {
        let f: Vec<&str> = l.split(',').collect();
        goal.insert((f[0] == "baseline", f[1].to_string(), f[3].to_string()), f[4] == "goal");
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("cmp/compare.json")).expect("json")).expect("parse");
    assert_eq!(json["a"]["policy"], "baseline");
    assert_eq!(json["b"]["policy"], STAGE1_ACTOR);
    for (k, robots) in ["1", "2"].iter().enumerate() {
        let row = &json["rows"][k];
        let count = |a: bool, b: bool| {
            (1000..1006)
                .filter(|s| {
                    let g = |baseline| goal[&(baseline, robots.to_string(), s.to_string())];
                    (g(true), g(false)) == (a, b)
                })
                .count()
        };
        assert_eq!(row["robots"], robots.parse::<u64>().expect("n"));
        assert_eq!(row["maps"], 6);
        assert_eq!(row["only_a"], count(true, false), "{row}");
        assert_eq!(row["only_b"], count(false, true), "{row}");
        let diff = (count(false, true) as f64 - count(true, false) as f64) / 6.0;
        assert!((row["difference"].as_f64().expect("d") - diff).abs() < 1e-9, "{row}");
    }
    assert!(
        text(&run).0.contains("| robots | maps | A | B | only A | only B |"),
        "{:?}",
        text(&run)
    );
    assert!(dir.join("cmp/compare.png").exists() && dir.join("cmp/compare.md").exists());
    // Maps no earlier table ran pair with nothing: an error, not an empty table.
    eval("elsewhere", "5000");
    let run = towline(&dir, &["compare", "ev", "elsewhere"]);
    assert_eq!(run.status.code(), Some(1));
    assert!(text(&run).1.contains("no map in common"), "{:?}", text(&run));
    // A label the file lacks is named, with the labels it has.
    let run = towline(&dir, &["compare", "ev", "ev", "--policy-b", "nobody"]);
    assert_eq!(run.status.code(), Some(1));
    let stderr = text(&run).1;
    assert!(stderr.contains("\"nobody\"") && stderr.contains("baseline"), "{stderr}");
    let run = towline(&dir, &["compare", "ev", "missing"]);
    assert_eq!(run.status.code(), Some(1));
    assert!(
        text(&run).1.contains("evaluation B: reading missing"),
        "{:?}",
        text(&run)
    );
}
