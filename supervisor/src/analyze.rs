//! `supervisor analyze`: what the theory says of a scenario before it runs.

use clap::Args;
use formation::{ManeuverFeedforward, analysis};
use scenario::Setup;
use serde::Serialize;

use scenario::ScenarioArgs;

#[derive(Debug, Args)]
pub struct AnalyzeArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Print exactly one JSON object on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// The analysis report; its keys are a contract for users' scripts.
#[derive(Debug, Serialize)]
pub struct Analysis {
    pub n: usize,
    pub law: String,
    pub leader: Option<usize>,
    /// With `leader = "auto"`: the chosen leader's `lambda_min` and the worst leader's.
    pub leader_choice: Option<formation::LeaderChoice>,
    pub removed_edge: [usize; 2],
    pub links: usize,
    pub null_dim: usize,
    pub lambda_min: f64,
    pub lambda_max: f64,
    pub dt_max: f64,
    pub dt: f64,
    pub steady_state: Option<Vec<[f64; 2]>>,
    pub alpha: Option<f64>,
    pub time_to_1e6: f64,
    pub steps_to_1e6: f64,
    /// Maneuver law: `tangent` or `secant`.
    pub maneuver_feedforward: Option<String>,
    /// Maneuver law, tangent feed-forward, rotated anchor: the symmetry error predicted at
    /// the last tick, first order in `dt`.
    pub tangent_plateau: Option<PlateauReport>,
}

/// The tangent feed-forward's predicted `cnv_full` at the last tick
/// ([`formation::analysis::TangentPlateau`]).
#[derive(Debug, Serialize)]
pub struct PlateauReport {
    /// The time of the last tick, seconds.
    pub t: f64,
    /// Predicted `cnv_full` there: `per_dt * dt` plus what the law's own decay leaves.
    pub cnv_full: f64,
    /// The plateau over `dt`.
    pub per_dt: f64,
    /// What the law's decay alone leaves at `t`.
    pub decay: f64,
}

impl Analysis {
    pub fn of(setup: &Setup) -> Self {
        let s = &setup.scenario;
        let f = &setup.formation;
        let limit = analysis::steady_state(f, &setup.initial);
        let time_to_1e6 = setup.spectrum().time_to_1e6();
        let maneuver = f.law() == formation::Law::Maneuver;
        let feedforward = f.maneuver_feedforward();
        let dt = s.formation.dt;
        let tangent_plateau = (maneuver && feedforward == ManeuverFeedforward::Tangent)
            .then(|| analysis::tangent_plateau(f, &setup.initial, dt, s.formation.steps))
            .flatten()
            .map(|p| PlateauReport {
                t: dt * s.formation.steps as f64,
                cnv_full: p.cnv_full,
                per_dt: p.per_dt,
                decay: p.decay,
            });
        Self {
            n: f.n(),
            law: f.law().name().to_string(),
            leader: f.law().is_anchored().then_some(f.leader() + 1),
            leader_choice: setup.leader_choice,
            removed_edge: s.formation.removed_edge(),
            links: f.tree().edges().len(),
            null_dim: setup.spectrum().null_dim,
            lambda_min: setup.spectrum().lambda_min,
            lambda_max: setup.spectrum().lambda_max,
            dt_max: setup.spectrum().dt_max(),
            dt: s.formation.dt,
            steady_state: limit
                .as_ref()
                .map(|(p, _)| p.iter().map(|v| [v.x, v.y]).collect()),
            alpha: limit.and_then(|(_, a)| a),
            time_to_1e6,
            steps_to_1e6: time_to_1e6 / s.formation.dt,
            maneuver_feedforward: maneuver.then(|| feedforward.name().to_string()),
            tangent_plateau,
        }
    }

    pub fn print_table(&self) {
        let opt = |v: Option<f64>| v.map_or("-".to_string(), |a| format!("{a:.9}"));
        println!(
            "formation   C_{}v, {} law, tree C_{} minus edge {:?}",
            self.n, self.law, self.n, self.removed_edge
        );
        if let Some(l) = self.leader {
            match &self.leader_choice {
                Some(c) => println!(
                    "leader      {l}   (auto: the largest lambda_min, {:.9}; the worst, leader {}, has {:.9}: {:.2}x slower)",
                    c.lambda_min,
                    c.worst,
                    c.worst_lambda_min,
                    c.lambda_min / c.worst_lambda_min
                ),
                None => println!("leader      {l}"),
            }
        }
        println!("links       {}", self.links);
        println!("null_dim    {}", self.null_dim);
        println!(
            "lambda_min  {:.9}   (convergence rate, 1/s)",
            self.lambda_min
        );
        println!("lambda_max  {:.9}", self.lambda_max);
        println!(
            "dt_max      {:.9}   (forward Euler is stable for dt < dt_max; dt = {})",
            self.dt_max, self.dt
        );
        println!(
            "time_to_1e6 {:.3} s   ({:.0} steps of dt)",
            self.time_to_1e6, self.steps_to_1e6
        );
        println!("alpha       {}", opt(self.alpha));
        match (&self.maneuver_feedforward, &self.tangent_plateau) {
            (Some(ff), Some(p)) => println!(
                "feedforward {ff}   (cnv_full {:.3e} predicted at t = {:.3} s: a plateau of \
                 {:.3e} = {:.6} dt, first order in dt, where forward Euler misses the reference's \
                 curve, and {:.3e} left of the law's decay; `secant` follows the curve exactly)",
                p.cnv_full,
                p.t,
                p.per_dt * self.dt,
                p.per_dt,
                p.decay
            ),
            (Some(ff), None) if ff == ManeuverFeedforward::Secant.name() => println!(
                "feedforward {ff}   (the moving frame follows zeta_(k+1) = (I - dt Q) zeta_k: \
                 no plateau, the error falls at lambda_min to rounding)"
            ),
            (Some(ff), None) => println!(
                "feedforward {ff}   (no predicted plateau: the anchor does not turn with the formation)"
            ),
            _ => {}
        }
        match &self.steady_state {
            Some(points) => {
                println!("steady_state");
                for (i, p) in points.iter().enumerate() {
                    println!("  {:>4}  {:>14.9} {:>14.9}", i + 1, p[0], p[1]);
                }
            }
            None => println!("steady_state -   (no closed form for this law and anchor)"),
        }
    }
}

pub fn run(args: &AnalyzeArgs) -> anyhow::Result<()> {
    let setup = args.scenario.setup()?;
    let report = Analysis::of(&setup);
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        report.print_table();
    }
    Ok(())
}
