//! `collect report`: demo files summarised (outcome, steps, final TCP
//! error against a reference path; a BC evaluation and an RL run folder
//! alongside) and a plot of generated vs executed paths.
use super::plan::{dist, mean_dist};
use super::{DemoError, Result, io, json_err};
use crate::formats::EpisodeEnd;
use crate::formats::demo::{Demo, Outcome, demo_files, read_demo};
use crate::formats::generated::load_trajectories;
use crate::formats::run::{self, Selected, TrainEval};
use crate::formats::sketch::SketchFile;
use crate::generator::raster;
use crate::support::camera::Calibration;
use crate::support::error::{LearnerError, write_atomic};
use plotters::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Per-demo numbers of a report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoReport {
    /// Demo index.
    pub demo: usize,
    /// Outcome (None: the file has no end line).
    pub outcome: Option<Outcome>,
    /// Steps recorded.
    pub steps: usize,
    /// Final measured TCP.
    pub final_tcp: [f64; 3],
    /// Final TCP to the end of the reference path, mm.
    pub final_error_mm: Option<f64>,
    /// Mean distance of the executed TCP path to the reference path, mm.
    pub path_error_mm: Option<f64>,
    /// Final TCP to the end of the generated trajectory, mm.
    pub final_vs_generated_mm: f64,
    /// Mean distance of the executed path to the generated trajectory, mm.
    pub tracking_error_mm: f64,
    /// Final TCP to the sketch's triangulated end dot (`--sketch`), mm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_vs_sketch_end_mm: Option<f64>,
}

/// Demo-level numbers of the report (so that a reader needs no log).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoTotals {
    /// Demos recorded.
    pub demos: usize,
    /// Of which ended in the task's success.
    pub successes: usize,
    /// Mean of `final_error_mm` over the demos that have it.
    pub mean_final_error_mm: Option<f64>,
    /// The sketch's end dots, triangulated (`--sketch`): the 3D point the
    /// sketch itself marks, base frame, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sketch_end: Option<[f64; 3]>,
    /// That point's distance from the reference path's end, mm: how far the
    /// sketch (a person's hand) itself is off what was meant, before any
    /// generator or arm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sketch_end_offset_mm: Option<f64>,
    /// Mean of `final_vs_sketch_end_mm`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_final_vs_sketch_end_mm: Option<f64>,
}

/// A BC evaluation, summarised (`bc eval --out`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BcSummary {
    /// The evaluation file.
    pub file: String,
    /// Evaluation episodes.
    pub episodes: usize,
    /// Successful episodes.
    pub successes: usize,
    /// successes / episodes.
    pub success_rate: f64,
}

/// An IBRL run, summarised (`rl run --out`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RlSummary {
    /// The run folder.
    pub dir: String,
    /// Training episodes (episodes.jsonl lines).
    pub episodes: usize,
    /// Training episodes that ended in success.
    pub successes: usize,
    /// Success rate of the last 10 training episodes.
    pub last10_success_rate: Option<f64>,
    /// Greedy evaluation episodes (eval.json), if it ran.
    pub greedy_episodes: Option<usize>,
    /// Greedy evaluation success rate.
    pub greedy_success_rate: Option<f64>,
    /// The greedy evaluations during training (summary.json `evals`).
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        serialize_with = "sorted_keys"
    )]
    pub evals: Option<Vec<TrainEval>>,
    /// The agent the final greedy evaluation took and the rule
    /// (summary.json `selected`).
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        serialize_with = "sorted_keys"
    )]
    pub selected: Option<Selected>,
}

/// `collect report`'s result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// One per demo file.
    pub demos: Vec<DemoReport>,
    /// Totals over `demos`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub totals: Option<DemoTotals>,
    /// The BC evaluation (`--bc-eval`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bc: Option<BcSummary>,
    /// The IBRL run (`--rl-dir`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rl: Option<RlSummary>,
}

/// Episodes and successes of an evaluation file.
fn eval_counts(path: &Path) -> Result<(usize, usize)> {
    let ends = run::read_eval_ends(path)?;
    let ok = ends.iter().filter(|e| **e == EpisodeEnd::Success).count();
    Ok((ends.len(), ok))
}

/// Summarises a `bc eval --out` file.
pub fn bc_summary(path: &Path) -> Result<BcSummary> {
    let (n, ok) = eval_counts(path)?;
    Ok(BcSummary {
        file: path.display().to_string(),
        episodes: n,
        successes: ok,
        success_rate: if n > 0 { ok as f64 / n as f64 } else { 0.0 },
    })
}

/// Summarises an `rl run --out` folder.
pub fn rl_summary(dir: &Path) -> Result<RlSummary> {
    let log = dir.join("episodes.jsonl");
    // the log must be there (an empty run is no run); a torn last line (a
    // crash mid-write) is not an episode
    std::fs::metadata(&log).map_err(io(&log))?;
    let ends: Vec<bool> = run::read_episode_ends(&log)?
        .iter()
        .map(|e| *e == EpisodeEnd::Success)
        .collect();
    let tail = &ends[ends.len().saturating_sub(10)..];
    let eval = dir.join("eval.json");
    let greedy = if eval.is_file() {
        Some(eval_counts(&eval)?)
    } else {
        None
    };
    let summary = dir.join("summary.json");
    let (evals, selected) = if summary.is_file() {
        let s = run::read_summary_selection(&summary)?;
        (s.evals, s.selected)
    } else {
        (None, None)
    };
    Ok(RlSummary {
        evals,
        selected,
        dir: dir.display().to_string(),
        episodes: ends.len(),
        successes: ends.iter().filter(|s| **s).count(),
        last10_success_rate: (!tail.is_empty())
            .then(|| tail.iter().filter(|s| **s).count() as f64 / tail.len() as f64),
        greedy_episodes: greedy.map(|g| g.0),
        greedy_success_rate: greedy.map(|(n, ok)| if n > 0 { ok as f64 / n as f64 } else { 0.0 }),
    })
}

/// Writes `v` with its keys in sorted order, as `report.json` always had
/// them (the summary's objects passed through as JSON values).
fn sorted_keys<T: Serialize, S: serde::Serializer>(
    v: &T,
    s: S,
) -> std::result::Result<S::Ok, S::Error> {
    serde_json::to_value(v)
        .map_err(serde::ser::Error::custom)?
        .serialize(s)
}

impl Report {
    /// Human-readable summary.
    pub fn text(&self) -> String {
        let mut s = String::new();
        let ok = self
            .demos
            .iter()
            .filter(|d| d.outcome == Some(Outcome::Success))
            .count();
        s.push_str(&format!(
            "demos collected: {} ({} successful)\n",
            self.demos.len(),
            ok
        ));
        for d in &self.demos {
            let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.1} mm"));
            s.push_str(&format!(
                "  demo {}: {:<9} {:>3} steps; final TCP vs intended end {}, path vs intended path {}; tracking of the generated path {:.1} mm (end {:.1} mm)\n",
                d.demo,
                d.outcome.map_or("unfinished".into(), |o| o.to_string()),
                d.steps,
                f(d.final_error_mm),
                f(d.path_error_mm),
                d.tracking_error_mm,
                d.final_vs_generated_mm,
            ));
        }
        if let Some(e) = self.totals.as_ref().and_then(|t| t.mean_final_error_mm) {
            s.push_str(&format!(
                "  mean final TCP vs intended end (--reference): {e:.1} mm\n"
            ));
        }
        if let Some(t) = &self.totals
            && let (Some(o), Some(e)) = (t.sketch_end_offset_mm, t.mean_final_vs_sketch_end_mm)
        {
            s.push_str(&format!(
                "  of which the sketch's own end dots (triangulated) are {o:.1} mm off the intended end; the demos end {e:.1} mm from those dots\n"
            ));
        }
        if let Some(b) = &self.bc {
            s.push_str(&format!(
                "BC alone: {}/{} successful ({:.2})\n",
                b.successes, b.episodes, b.success_rate
            ));
        }
        if let Some(r) = &self.rl {
            let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
            s.push_str(&format!(
                "IBRL: {} successes in {} training episodes (last 10: {}); greedy {} over {} episodes\n",
                r.successes,
                r.episodes,
                f(r.last10_success_rate),
                f(r.greedy_success_rate),
                r.greedy_episodes.unwrap_or(0)
            ));
        }
        s
    }
}

/// Distance from `p` to the polyline `path`.
fn executed(d: &Demo) -> Vec<[f64; 3]> {
    d.steps
        .iter()
        .map(|s| [s.obs.tcp_pose[0], s.obs.tcp_pose[1], s.obs.tcp_pose[2]])
        .collect()
}

/// What `collect report` summarises and where it writes (see `s2s-learner collect report --help`).
#[derive(Debug, Clone)]
pub struct ReportOptions {
    /// Folder of demo files (`collect run --out`).
    pub dir: PathBuf,
    /// Reference 3D path (e.g.
    pub reference: Option<PathBuf>,
    /// Write a PNG plot here.
    pub plot: Option<PathBuf>,
    /// Write the summary JSON here.
    pub out: Option<PathBuf>,
    /// A `bc eval --out` file to summarise in the report.
    pub bc_eval: Option<PathBuf>,
    /// An `rl run --out` folder (episodes.jsonl, eval.json).
    pub rl_dir: Option<PathBuf>,
    /// The sketch the demos were generated from (with `--calibration`): its end dots are
    /// triangulated, so the end error splits into the sketch's own offset from
    /// `--reference` and the demos' offset from the sketch.
    pub sketch: Option<PathBuf>,
    /// calibration.json of the cameras the sketch was drawn on.
    pub calibration: Option<PathBuf>,
}

/// `collect report`.
pub fn report(a: &ReportOptions) -> Result<Report> {
    let files = demo_files(&a.dir)?;
    if files.is_empty() {
        return Err(DemoError::Invalid(format!(
            "no demo-*.jsonl in {}",
            a.dir.display()
        )));
    }
    let demos: Vec<Demo> = files
        .iter()
        .map(|f| read_demo(f))
        .collect::<crate::Result<_>>()?;
    let reference = match &a.reference {
        Some(p) => load_trajectories(p)?.into_iter().next(),
        None => None,
    };
    let sketch_end = match (&a.sketch, &a.calibration) {
        (Some(sk), Some(cal)) => Some(sketch_end_point(sk, cal)?),
        _ => None,
    };
    let mut out = Vec::new();
    for d in &demos {
        let ex = executed(d);
        let fin = d
            .end
            .as_ref()
            .map(|e| e.final_tcp)
            .or(ex.last().copied())
            .unwrap_or(d.header.start_tcp);
        let gen_path = &d.header.trajectory;
        out.push(DemoReport {
            demo: d.header.demo,
            outcome: d.end.as_ref().map(|e| e.outcome),
            steps: d.steps.len(),
            final_tcp: fin,
            final_error_mm: reference
                .as_ref()
                .and_then(|r| r.last())
                .map(|e| dist(fin, *e) * 1e3),
            path_error_mm: reference.as_ref().map(|r| mean_dist(&ex, r) * 1e3),
            final_vs_generated_mm: gen_path.last().map_or(f64::NAN, |e| dist(fin, *e) * 1e3),
            tracking_error_mm: mean_dist(&ex, &d.header.waypoints) * 1e3,
            final_vs_sketch_end_mm: sketch_end.map(|e| dist(fin, e) * 1e3),
        });
    }
    let mean = |v: Vec<f64>| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    let with_err: Vec<f64> = out.iter().filter_map(|d| d.final_error_mm).collect();
    let totals = DemoTotals {
        demos: out.len(),
        successes: out
            .iter()
            .filter(|d| d.outcome == Some(Outcome::Success))
            .count(),
        mean_final_error_mm: mean(with_err),
        sketch_end,
        sketch_end_offset_mm: sketch_end
            .zip(reference.as_ref().and_then(|r| r.last().copied()))
            .map(|(s, r)| dist(s, r) * 1e3),
        mean_final_vs_sketch_end_mm: mean(
            out.iter()
                .filter_map(|d| d.final_vs_sketch_end_mm)
                .collect(),
        ),
    };
    let rep = Report {
        demos: out,
        totals: Some(totals),
        bc: a.bc_eval.as_deref().map(bc_summary).transpose()?,
        rl: a.rl_dir.as_deref().map(rl_summary).transpose()?,
    };
    if let Some(o) = &a.out {
        let text = serde_json::to_string_pretty(&rep).map_err(json_err(o))?;
        write_atomic(o, &text)?;
    }
    if let Some(p) = &a.plot {
        plot(p, &demos, reference.as_deref())?;
    }
    Ok(rep)
}

/// The 3D point a sketch's end dots mark: the last point of each view's
/// polyline, triangulated with the calibration (`anchor::triangulate`).
fn sketch_end_point(sketch: &Path, calibration: &Path) -> Result<[f64; 3]> {
    let cal = Calibration::load(calibration)
        .map_err(|e| DemoError::Invalid(format!("{}: {e}", calibration.display())))?;
    let pair = SketchFile::load(sketch)
        .and_then(|f| f.validate(&cal))
        .map_err(|e| DemoError::Invalid(format!("{}: {e}", sketch.display())))?;
    let [a, b] = &pair.image_px;
    let (Some(ea), Some(eb)) = (a.last(), b.last()) else {
        return Err(DemoError::Invalid(format!(
            "{}: a view has no points",
            sketch.display()
        )));
    };
    crate::generator::anchor::triangulate(&cal, [*ea, *eb])
        .map(|t| t.point)
        .ok_or_else(|| {
            DemoError::Invalid(format!(
                "{}: the end dots of the two views do not triangulate",
                sketch.display()
            ))
        })
}

const COLOURS: [RGBColor; 6] = [
    RGBColor(220, 0, 0),
    RGBColor(0, 90, 220),
    RGBColor(200, 0, 200),
    RGBColor(0, 170, 170),
    RGBColor(255, 140, 0),
    RGBColor(0, 150, 0),
];

/// Two panels (top view x–y, side view x–z): reference (black), generated
/// trajectories (thin), executed TCP paths (thick, same colour).
fn plot(path: &Path, demos: &[Demo], reference: Option<&[[f64; 3]]>) -> Result<()> {
    let e = |m: String| {
        DemoError::Learner(LearnerError::Plot {
            path: path.to_path_buf(),
            msg: m,
        })
    };
    let mut all: Vec<[f64; 3]> = Vec::new();
    for d in demos {
        all.extend(&d.header.trajectory);
        all.extend(executed(d));
    }
    if let Some(r) = reference {
        all.extend(r);
    }
    let range = |i: usize| {
        let lo = all.iter().map(|p| p[i]).fold(f64::INFINITY, f64::min);
        let hi = all.iter().map(|p| p[i]).fold(f64::NEG_INFINITY, f64::max);
        let pad = ((hi - lo) * 0.08).max(0.01);
        (lo - pad)..(hi + pad)
    };
    let size = (1200u32, 560u32);
    let mut buf = vec![0u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&WHITE).map_err(|x| e(x.to_string()))?;
        let areas = root.split_evenly((1, 2));
        for (area, (ax, name)) in areas
            .iter()
            .zip([(1usize, "top view: y"), (2, "side view: z")])
        {
            let mut chart = ChartBuilder::on(area)
                .caption(
                    format!(
                        "{name} vs x (m); black: sketch path, thin: generated, thick: executed"
                    ),
                    ("sans-serif", 14),
                )
                .margin(8)
                .x_label_area_size(30)
                .y_label_area_size(50)
                .build_cartesian_2d(range(0), range(ax))
                .map_err(|x| e(x.to_string()))?;
            chart
                .configure_mesh()
                .light_line_style(BLACK.mix(0.06))
                .label_style(("sans-serif", 11))
                .draw()
                .map_err(|x| e(x.to_string()))?;
            if let Some(r) = reference {
                chart
                    .draw_series(LineSeries::new(
                        r.iter().map(|p| (p[0], p[ax])),
                        BLACK.stroke_width(2),
                    ))
                    .map_err(|x| e(x.to_string()))?;
            }
            for (k, d) in demos.iter().enumerate() {
                let c = COLOURS[k % COLOURS.len()];
                chart
                    .draw_series(LineSeries::new(
                        d.header.trajectory.iter().map(|p| (p[0], p[ax])),
                        c.mix(0.6).stroke_width(1),
                    ))
                    .map_err(|x| e(x.to_string()))?
                    .label(format!(
                        "demo {}: {}",
                        d.header.demo,
                        d.end
                            .as_ref()
                            .map_or("unfinished".into(), |x| x.outcome.to_string())
                    ))
                    .legend(move |(x, y)| {
                        PathElement::new([(x, y), (x + 16, y)], c.stroke_width(3))
                    });
                let ex = executed(d);
                chart
                    .draw_series(LineSeries::new(
                        ex.iter().map(|p| (p[0], p[ax])),
                        c.stroke_width(3),
                    ))
                    .map_err(|x| e(x.to_string()))?;
                if let Some(s) = ex.first() {
                    chart
                        .draw_series(std::iter::once(Circle::new(
                            (s[0], s[ax]),
                            4,
                            GREEN.filled(),
                        )))
                        .map_err(|x| e(x.to_string()))?;
                }
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK.mix(0.3))
                .label_font(("sans-serif", 11))
                .draw()
                .map_err(|x| e(x.to_string()))?;
        }
        root.present().map_err(|x| e(x.to_string()))?;
    }
    raster::write_png(path, &buf, size.0 as usize, size.1 as usize, 1)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::sketch::{sketch, test_args};
    use super::*;
    use crate::formats::demo::{
        ControllerInfo, DEMO_FORMAT_VERSION, DemoEnd, DemoHeader, DemoLine, DemoWriter,
    };
    use s2s_shm::ControllerStatus;

    /// `report --sketch`: the end error splits into the sketch's own
    /// offset (its end dots, triangulated, vs the reference end) and the
    /// demo's offset from those dots.
    #[test]
    fn report_splits_the_end_error_at_the_sketch_dots() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let cal = d.join("calibration.json");
        Calibration::default_ur3e().save(&cal).unwrap();
        let end = [-0.25, -0.05, 0.03];
        let sketch_for = |seed: Option<u64>, name: &str| {
            let a = test_args(&cal, end, seed, None, d, name);
            sketch(&a).unwrap();
            (a.out, a.path_out)
        };
        let demos = d.join("demos");
        std::fs::create_dir_all(&demos).unwrap();
        let final_tcp = [end[0] + 0.003, end[1], end[2] + 0.004];
        {
            let mut w = DemoWriter::create(&demos.join("demo-000.jsonl")).unwrap();
            w.push(&DemoLine::Header(DemoHeader {
                version: DEMO_FORMAT_VERSION,
                demo: 0,
                namespace: "ns".into(),
                trajectory_file: "gen.json".into(),
                trajectory: vec![[-0.3, -0.1, 0.25], end],
                waypoints: vec![[-0.3, -0.1, 0.25], end],
                start_tcp: [-0.3, -0.1, 0.25],
                gripper: 0.0,
                gripper_rule: None,
                step: 0.009,
                episode_id: 1,
                controller: ControllerInfo::of(&ControllerStatus::default()),
            }))
            .unwrap();
            w.push(&DemoLine::End(DemoEnd {
                outcome: Outcome::Success,
                steps: 0,
                reward: 1.0,
                final_tcp,
            }))
            .unwrap();
            w.sync().unwrap();
        }
        let args = |sk: &Path, path: &Path| ReportOptions {
            dir: demos.clone(),
            reference: Some(path.to_path_buf()),
            plot: None,
            out: None,
            bc_eval: None,
            rl_dir: None,
            sketch: Some(sk.to_path_buf()),
            calibration: Some(cal.clone()),
        };
        // The exact projection: its dots triangulate onto the reference end.
        let (sk, path) = sketch_for(None, "exact");
        let r = report(&args(&sk, &path)).unwrap();
        let t = r.totals.clone().unwrap();
        assert!(t.sketch_end_offset_mm.unwrap() < 0.5, "{t:?}");
        let e = r.demos[0].final_error_mm.unwrap();
        assert!((e - 5.0).abs() < 1e-6, "{e}");
        assert!((r.demos[0].final_vs_sketch_end_mm.unwrap() - 5.0).abs() < 0.5);
        // A person's hand: the dots move, and the two parts bound the whole.
        let (sk, path) = sketch_for(Some(3), "hand");
        let r = report(&args(&sk, &path)).unwrap();
        let t = r.totals.clone().unwrap();
        let (o, f) = (
            t.sketch_end_offset_mm.unwrap(),
            t.mean_final_vs_sketch_end_mm.unwrap(),
        );
        assert!(
            o > 1.0,
            "the hand-drawn dots should be off the reference: {t:?}"
        );
        assert!(
            e <= o + f + 1e-6 && e >= (o - f).abs() - 1e-6,
            "{e} vs {o} + {f}"
        );
        assert!(r.text().contains("off the intended end"));
        // --sketch without a readable calibration names the file.
        let mut bad = args(&sk, &path);
        bad.calibration = Some(d.join("missing.json"));
        let err = report(&bad).unwrap_err().to_string();
        assert!(err.contains("missing.json"), "{err}");
    }

    #[test]
    fn an_rl_run_is_summarised_from_its_files_through_the_typed_readers() {
        let d = tempfile::tempdir().unwrap();
        let ep = |end: &str| {
            format!(
                "{{\"episode\":0,\"env_steps\":60,\"steps\":60,\"env_return\":1.0,\"end\":\"{end}\",\"il_frac\":0.5,\"updates\":3,\"warmup\":false,\"final_goal_dist\":0.01}}\n"
            )
        };
        let log = [ep("success"), ep("truncated"), ep("success")].concat();
        std::fs::write(d.path().join("episodes.jsonl"), log + "{\"torn").unwrap();
        std::fs::write(
            d.path().join("eval.json"),
            r#"{"policy":"p","success_rate":0.5,"episodes":[
                {"end":"success","steps":3,"env_return":1.0,"final_goal_dist":0.0},
                {"end":"fault","steps":3,"env_return":0.0,"final_goal_dist":0.1}]}"#,
        )
        .unwrap();
        // what serde_json writes for NaN: null (no loss, no episodes yet)
        std::fs::write(
            d.path().join("summary.json"),
            r#"{"final_success_rate":null,"last_update":{"disc_loss":null},
                "evals":[{"env_steps":500,"updates":250,"success_rate":1.0,"episodes":10}],
                "selected":{"rule":"best","env_steps":500,"during_rate":1.0,"policy":"ibrl"}}"#,
        )
        .unwrap();
        let r = rl_summary(d.path()).unwrap();
        assert_eq!((r.episodes, r.successes), (3, 2));
        assert_eq!(
            (r.greedy_episodes, r.greedy_success_rate),
            (Some(2), Some(0.5))
        );
        let text = serde_json::to_string(&r).unwrap();
        assert!(
            text.contains(
                r#""selected":{"during_rate":1.0,"env_steps":500,"policy":"ibrl","rule":"best"}"#
            ),
            "{text}"
        );
        assert!(
            text.contains(
                r#""evals":[{"env_steps":500,"episodes":10,"success_rate":1.0,"updates":250}]"#
            ),
            "{text}"
        );
    }
}
