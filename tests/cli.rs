//! The CLI contracts of `demine scenarios`, `demine simulate`,
//! `demine reconstruct` and `demine report` (and `demine demo`'s refusal of bad
//! options), run as a user would run them.

mod common;

use std::process::Command;

fn demine(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_demine"))
        .args(args)
        .output()
        .expect("run demine")
}

const SEEDS: [&str; 11] = [
    "seed-I-0",
    "seed-I-45",
    "seed-I-90",
    "seed-L-0",
    "seed-L-45",
    "seed-L-90",
    "seed-C-0",
    "seed-C-90",
    "seed-E-0",
    "seed-E-90",
    "seed-copper-loop",
];

#[test]
fn scenarios_lists_the_paper_cases_and_the_demo() {
    let out = demine(&["scenarios"]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    let names: Vec<&str> = text.lines().collect();
    for name in SEEDS.iter().chain(&["demo-minefield"]) {
        assert!(names.contains(name), "{name} missing from:\n{text}");
    }
}

#[test]
fn simulate_then_reconstruct_every_seed_case() {
    let dir = common::temp_dir("cli");
    for name in SEEDS {
        let (csv, truth, result, png) = (
            dir.join(format!("{name}.csv")),
            dir.join(format!("{name}.json")),
            dir.join(format!("{name}-r.json")),
            dir.join(format!("{name}.png")),
        );
        let out = demine(&[
            "simulate",
            "--scenario",
            name,
            "--out",
            &csv.to_string_lossy(),
            "--truth",
            &truth.to_string_lossy(),
            "--seed",
            "3",
        ]);
        assert!(
            out.status.success(),
            "simulate {name}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = std::fs::read_to_string(&csv).expect("samples csv");
        assert!(
            text.starts_with("x,y,h,value"),
            "{name}: header {:?}",
            text.lines().next()
        );
        assert!(
            text.lines().count() > 1000,
            "{name}: only {} rows",
            text.lines().count()
        );
        let geo: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&truth).expect("truth"))
                .expect("truth json");
        assert!(
            matches!(geo["type"].as_str(), Some("Polygon" | "MultiPolygon")),
            "{name}: {geo}"
        );

        let out = demine(&[
            "reconstruct",
            "--input",
            &csv.to_string_lossy(),
            "--out",
            &result.to_string_lossy(),
            "--png",
            &png.to_string_lossy(),
        ]);
        assert!(
            out.status.success(),
            "reconstruct {name}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&result).expect("result"))
                .expect("result json");
        for key in ["shape", "class", "confidence", "features"] {
            assert!(r.get(key).is_some(), "{name}: result lacks {key}: {r}");
        }
        for key in [
            "area_m2",
            "length_m",
            "width_m",
            "orientation_deg",
            "holes",
            "parts",
        ] {
            assert!(
                r["features"].get(key).is_some(),
                "{name}: features lack {key}"
            );
        }
        assert!(
            std::fs::read(&png).expect("png").starts_with(b"\x89PNG"),
            "{name}: not a PNG"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_strip_fit_draws_the_es_three_arms() {
    // The robot's own scan of the E (seed 2): the default method, which fits strip
    // primitives on every shape but a bar, draws its three arms (an E's skeleton has
    // exactly three ends), and so does `--strips` (strips on bars too). Its back lies
    // 3 cm inside its arms' ends until the fit tries moving strips sideways. Over the
    // robot's own E scans (E-0 and E-90, seeds 1-3, 2026-12-21) the default method
    // resolves 5 of 6 (three ends, each arm tip within 5 cm; 1 of 6 with the sheet
    // estimate alone), so this is one scan it resolves, not a promise for every scan
    // (docs/reconstruction.md).
    let dir = common::temp_dir("cli-strips");
    let (csv, truth) = (dir.join("e.csv"), dir.join("e.json"));
    let out = demine(&[
        "simulate",
        "--scenario",
        "seed-E-0",
        "--out",
        &csv.to_string_lossy(),
        "--truth",
        &truth.to_string_lossy(),
        "--seed",
        "2",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ends = |extra: &[&str]| {
        let result = dir.join("r.json");
        let mut args = vec![
            "reconstruct",
            "--input",
            csv.to_str().expect("utf-8 path"),
            "--out",
            result.to_str().expect("utf-8 path"),
        ];
        args.extend_from_slice(extra);
        let out = demine(&args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&result).expect("result"))
                .expect("result json");
        r["features"]["skeleton_ends"]
            .as_u64()
            .expect("skeleton ends")
    };
    assert_eq!(ends(&[]), 3);
    assert_eq!(ends(&["--strips"]), 3);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_input_gives_a_one_line_reason_and_a_failure_exit() {
    let dir = common::temp_dir("cli-bad");
    let cases = [
        ("empty", ""),
        ("missing-column", "x,y,value\n0,0,1\n"),
        ("nan", "x,y,h,value\n0,0,0.1,NaN\n0.1,0,0.1,2\n"),
        ("too-few", "x,y,h,value\n0,0,0.1,1\n"),
        ("absurd", "x,y,h,value\n0,0,0.1,1\n900000,0,0.1,1\n"),
    ];
    for (name, body) in cases {
        let input = dir.join(format!("{name}.csv"));
        std::fs::write(&input, body).expect("write input");
        let out = demine(&[
            "reconstruct",
            "--input",
            &input.to_string_lossy(),
            "--out",
            &dir.join("r.json").to_string_lossy(),
        ]);
        assert!(!out.status.success(), "{name}: accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        let last = err
            .lines()
            .filter(|l| !l.trim().is_empty())
            .collect::<Vec<_>>();
        assert_eq!(last.len(), 1, "{name}: expected one line, got:\n{err}");
    }
    let missing = demine(&[
        "reconstruct",
        "--input",
        "/nonexistent/samples.csv",
        "--out",
        "/tmp/x.json",
    ]);
    assert!(!missing.status.success());
    let unknown = demine(&[
        "simulate",
        "--scenario",
        "no-such-scenario",
        "--out",
        "/tmp/a.csv",
        "--truth",
        "/tmp/a.json",
    ]);
    assert!(!unknown.status.success());
    // A strip cut into no cells is refused before anything starts.
    let no_cells = demine(&["demo", "--headless", "--cells-per-strip", "0"]);
    assert!(!no_cells.status.success());
    assert!(
        String::from_utf8_lossy(&no_cells.stderr).contains("cells-per-strip"),
        "{}",
        String::from_utf8_lossy(&no_cells.stderr)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn report_reads_a_store_and_refuses_what_is_not_one() {
    let dir = common::temp_dir("cli-report");
    let one_line = |out: &std::process::Output| {
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        assert!(!out.status.success(), "accepted: {err}");
        assert_eq!(
            err.lines().filter(|l| !l.trim().is_empty()).count(),
            1,
            "{err}"
        );
        err
    };
    let missing = dir.join("none.sqlite");
    let err = one_line(&demine(&["report", "--db", &missing.to_string_lossy()]));
    assert!(err.contains("none.sqlite"), "{err}");
    let text = dir.join("notes.sqlite");
    std::fs::write(&text, "not a database, just notes\n").expect("write");
    one_line(&demine(&["report", "--db", &text.to_string_lossy()]));
    // A store with nothing in it yet: a report with nothing in it.
    let empty = dir.join("base.sqlite");
    drop(demine_basestation::store::Store::open(&empty).expect("a new store"));
    let json = dir.join("report.json");
    let out = demine(&[
        "report",
        "--db",
        &empty.to_string_lossy(),
        "--report",
        &json.to_string_lossy(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(table.contains("truth not known"), "{table}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("written")).expect("JSON");
    assert!(
        r["targets_found"].is_null() && r["targets"].as_array().is_some_and(|t| t.is_empty()),
        "{r}"
    );
    // With a scenario the truth is known: nothing found of its 15.
    let out = demine(&[
        "report",
        "--db",
        &empty.to_string_lossy(),
        "--scenario",
        "demo-minefield",
    ]);
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("0 / 15"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// Samples written, from `demine simulate`'s report on stderr.
fn samples_written(out: &std::process::Output) -> usize {
    let err = String::from_utf8_lossy(&out.stderr);
    err.split_whitespace()
        .skip_while(|w| *w != "wrote")
        .nth(1)
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no sample count in:\n{err}"))
}

#[test]
fn simulate_takes_the_agent_settings_from_a_robot_config() {
    let dir = common::temp_dir("cli-simulate-config");
    let path = |f: &str| dir.join(f).to_string_lossy().to_string();
    let run = |extra: &[&str]| {
        let (csv, truth) = (path("s.csv"), path("t.json"));
        let mut args = vec![
            "simulate",
            "--scenario",
            "seed-I-0",
            "--out",
            &csv,
            "--truth",
            &truth,
        ];
        args.extend_from_slice(extra);
        demine(&args)
    };
    let default = run(&[]);
    assert!(default.status.success(), "{default:?}");
    // A longer shape window: a longer scan, more samples.
    std::fs::write(path("long.toml"), "[agent]\nshape_window_m = 0.8\n").expect("write config");
    let long_cfg = path("long.toml");
    let long = run(&["--robot-config", &long_cfg]);
    assert!(long.status.success(), "{long:?}");
    assert!(
        samples_written(&long) > samples_written(&default),
        "{} samples with a 0.8 m window, {} with the default",
        samples_written(&long),
        samples_written(&default)
    );
    // A setting that does not exist: refused with the file named.
    std::fs::write(path("bad.toml"), "[agent]\nshape_windw_m = 0.3\n").expect("write config");
    let bad_cfg = path("bad.toml");
    let bad = run(&["--robot-config", &bad_cfg]);
    assert!(!bad.status.success());
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("bad.toml"),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// On grass: the head skims the grass, not its tops, and `demine simulate` keeps the
/// scan's samples as the base station would.
///
/// Regression 1: `demine simulate` used to drop every reading more than 5 cm over the
/// set height (89 % of an L's scan under full grass with the 1 cm height map), where
/// the base station keeps those within 5 cm of the scan's median height. Both now keep
/// a scan's samples by that one rule.
///
/// Regression 2: with 1 cm map cells too few laser returns reached the ground between
/// the grass for a cell to trust it, and the head rode over the tops (median 0.164 m
/// here); with 2 cm cells it rides at 0.135 m.
#[test]
fn simulate_over_grass_skims_it_and_keeps_the_scan_as_the_base_station_would() {
    let dir = common::temp_dir("cli-simulate-grass");
    let path = |f: &str| dir.join(f).to_string_lossy().to_string();
    let seed_l = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/scenarios/seed-L-0.toml"),
    )
    .expect("seed scenario");
    let grass: String = seed_l
        .lines()
        .map(|l| match l.split(" = ").next() {
            Some("vegetation_cover") => "vegetation_cover = 1.0".to_string(),
            Some("vegetation_height_m") => "vegetation_height_m = 0.12".to_string(),
            _ => l.to_string(),
        })
        .collect::<Vec<_>>()
        .join("\n");
    assert_ne!(
        grass, seed_l,
        "the scenario has no vegetation settings to change"
    );
    std::fs::write(path("grass.toml"), grass).expect("write scenario");
    std::fs::write(path("fine.toml"), "[agent.map]\ncell_m = 0.01\n").expect("write config");
    // The scan's coil heights, sorted.
    let heights = |extra: &[&str]| -> Vec<f64> {
        let (scenario, csv, truth) = (path("grass.toml"), path("s.csv"), path("t.json"));
        let mut args = vec![
            "simulate",
            "--scenario",
            &scenario,
            "--out",
            &csv,
            "--truth",
            &truth,
            "--seed",
            "1",
        ];
        args.extend_from_slice(extra);
        let out = demine(&args);
        assert!(out.status.success(), "{out:?}");
        let text = std::fs::read_to_string(&csv).expect("samples csv");
        let mut h: Vec<f64> = text
            .lines()
            .skip(1)
            .filter_map(|l| l.split(',').nth(2)?.parse().ok())
            .collect();
        h.sort_by(f64::total_cmp);
        h
    };
    // The 1 cm map: the head rides high, and the scan is still kept whole.
    let fine_cfg = path("fine.toml");
    let h = heights(&["--robot-config", &fine_cfg]);
    assert!(h.len() > 5000, "only {} samples over grass", h.len());
    let (median, top) = (h[h.len() / 2], h[h.len() - 1]);
    let high = h.iter().filter(|&&v| v > 0.15).count();
    assert!(
        high * 4 > h.len(),
        "{high} of {} samples above 0.15 m",
        h.len()
    );
    assert!(
        top <= median + 0.06,
        "a sample at {top} m, median {median} m"
    );
    // The default map: the head skims the grass.
    let h = heights(&[]);
    assert!(h.len() > 5000, "only {} samples over grass", h.len());
    let median = h[h.len() / 2];
    assert!(
        median < 0.15,
        "the coil rides at {median} m (median) over grass"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
