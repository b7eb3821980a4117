//! `supervisor analyze`: what the theory says of a scenario before it runs.

use clap::Args;
use formation::analysis;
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
}

impl Analysis {
    pub fn of(setup: &Setup) -> Self {
        let s = &setup.scenario;
        let f = &setup.formation;
        let limit = analysis::steady_state(f, &setup.initial);
        let time_to_1e6 = setup.spectrum().time_to_1e6();
        Self {
            n: f.n(),
            law: f.law().name().to_string(),
            leader: f.law().is_anchored().then_some(f.leader() + 1),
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
        }
    }

    pub fn print_table(&self) {
        let opt = |v: Option<f64>| v.map_or("-".to_string(), |a| format!("{a:.9}"));
        println!(
            "formation   C_{}v, {} law, tree C_{} minus edge {:?}",
            self.n, self.law, self.n, self.removed_edge
        );
        if let Some(l) = self.leader {
            println!("leader      {l}");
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
