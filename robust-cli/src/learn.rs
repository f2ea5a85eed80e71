//! `robust learn`: the learning loop on a simulated plant, with a table, figures and a report.
//!
//! In: the problem options of `solve`, the plant options (`--plant NAME=VALUE`, see
//! `robust_models::plants`), the number of episodes and rollouts, the evaluation's samples and
//! seed. Out: one table row per episode on stdout (solver status, whether the solution was
//! deployed, gain, final errors on the plant of the deployed policy, open loop and TVLQR,
//! data points, fit time), the solver's iteration log of every solve before its episode's row
//! (unless `--quiet`), a spinner with the phase on stderr, the JSON report (`--json`) and the
//! figures (`--out`): the final errors over the episodes and the learned ellipsoids'
//! half-axes `c sqrt(Sigma_k)` along the trajectory.

use crate::args::ProblemArgs;
use crate::error::CliError;
use crate::problem;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use robust_core::derivatives::Discretization;
use robust_core::ipm::{IterationRecord, LogWriter, Observer};
use robust_core::learn::{self, EpisodeOutcome, LearnObserver, LearnSettings, Phase};
use robust_core::plot::{self, BarFigure, CurveFigure};
use robust_core::sim::{MonteCarloSettings, NoiseModel, Saturation};
use robust_core::transcription::{Scenario, Weight};
use robust_core::{Model, ModelVisitor};
use serde::Serialize;
use std::io::Write;
use std::ops::ControlFlow;
use std::path::PathBuf;

/// `robust learn`.
#[derive(Debug, Args)]
#[command(allow_negative_numbers = true)]
pub struct LearnArgs {
    /// The problem and the solver (the solver's log is not printed; a spinner shows progress).
    #[command(flatten)]
    pub problem: ProblemArgs,
    /// A plant option: a model parameter (`b2=0.02`), `coulomb=C`, `lag=SECONDS`,
    /// `delay=STEPS`, `substeps=N`, or `paper` for the ball and beam (repeatable).
    #[arg(long = "plant", value_name = "NAME=VALUE")]
    pub plant: Vec<String>,
    /// Learning episodes after episode 0.
    #[arg(long, default_value_t = 3)]
    pub episodes: usize,
    /// Rollouts on the plant per learning episode.
    #[arg(long, default_value_t = 20)]
    pub rollouts: usize,
    /// Monte Carlo samples of each episode's evaluation.
    #[arg(long, default_value_t = 100)]
    pub samples: usize,
    /// Seed of the evaluation's noise (the data rollouts use 1000 + episode).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// `c` of `S_k = (c^2 Sigma_k)^-1`.
    #[arg(long, default_value_t = 2.0, value_name = "C")]
    pub confidence: f64,
    /// Inducing points of each Gaussian process.
    #[arg(long, default_value_t = 200, value_name = "M")]
    pub inducing: usize,
    /// The shortest length scale the processes' fit may choose, in standard deviations of the
    /// input over the data (at most 1): a smoothness prior on the learned mean, whose Hessian
    /// the re-solves take.
    #[arg(long, default_value_t = learn::LOOP_MIN_LENGTH_SCALE, value_name = "L")]
    pub min_length_scale: f64,
    /// Clip the applied controls to the control bounds.
    #[arg(long)]
    pub saturate: bool,
    /// The learned mean's derivatives in the solves: `third-order` (the default: the mean
    /// expanded to third order at each point, every derivative the solver takes the exact
    /// one), `exact` (every order, through the kernel sum over dual numbers: the reference,
    /// slower), `second-order` (exact gradients of every robust form, no third derivatives of
    /// the mean) or `first-order` (linearised: exact Jacobians of the dynamics, no curvature;
    /// only without a robust term).
    #[arg(long, value_enum, default_value_t = MeanDerivativesArg::ThirdOrder)]
    pub mean_derivatives: MeanDerivativesArg,
    /// Take the learned covariance from processes that also see the previous command
    /// `u_{k-1}` (for plants whose actuator delays or lags).
    #[arg(long)]
    pub history_covariance: bool,
    /// Weight of the trust region around the previous trajectory in the re-solves, in the
    /// learned kernel's length scales (0: none).
    #[arg(long, default_value_t = 0.0, value_name = "RHO")]
    pub trust_region: f64,
    /// Data rollouts count while their deviation stays within TUBE times the scenario's
    /// deviation ellipsoid.
    #[arg(long, default_value_t = 10.0, value_name = "TUBE")]
    pub tube: f64,
    /// Re-solve only the trajectory on the learned model and keep episode 0's gain.
    #[arg(long)]
    pub keep_gain: bool,
    /// Deploy every re-solve on the plant, converged or not (by default a re-solve that is
    /// neither optimal nor acceptable keeps the last deployed policy).
    #[arg(long)]
    pub deploy_unconverged: bool,
}

/// `--mean-derivatives`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MeanDerivativesArg {
    /// Every order, through the kernel sum over dual numbers.
    Exact,
    /// The mean expanded to third order at each point (the exact mode's derivatives up to the
    /// third, which every solve takes, with the kernel sum once in `f64`).
    ThirdOrder,
    /// The mean's value, gradient and Hessian at each point (exact gradients of every robust
    /// form, no third derivatives of the mean).
    SecondOrder,
    /// The mean's value and gradient at each point (exact Jacobians, no curvature of the mean;
    /// only without a robust term, e.g. with `--keep-gain`).
    FirstOrder,
}

impl From<MeanDerivativesArg> for learn::MeanDerivatives {
    fn from(a: MeanDerivativesArg) -> Self {
        match a {
            MeanDerivativesArg::Exact => learn::MeanDerivatives::Exact,
            MeanDerivativesArg::ThirdOrder => learn::MeanDerivatives::ThirdOrder,
            MeanDerivativesArg::SecondOrder => learn::MeanDerivatives::SecondOrder,
            MeanDerivativesArg::FirstOrder => learn::MeanDerivatives::FirstOrder,
        }
    }
}

/// The JSON report of `robust learn`.
#[derive(Debug, Serialize)]
struct LearnReport {
    model: String,
    plant: Vec<String>,
    plant_options: Vec<String>,
    rollouts: usize,
    confidence: f64,
    evaluation: MonteCarloSettings,
    episodes: Vec<learn::Episode>,
}

/// `robust learn <MODEL>`.
pub fn run(args: &LearnArgs) -> Result<(), CliError> {
    crate::commands::visit(&args.problem, Learn(args))
}

struct Learn<'a>(&'a LearnArgs);

impl ModelVisitor for Learn<'_> {
    type Output = Result<(), CliError>;

    fn visit<M: Model<NX, NU>, const NX: usize, const NU: usize>(self, model: M) -> Self::Output {
        let args = self.0;
        let model = problem::configure(model, &args.problem.params)?;
        let mut scenario = problem::scenario(&args.problem)?;
        scenario
            .validate(NX, NU)
            .map_err(robust_core::transcription::TrajectoryError::from)?;
        let solver = problem::settings(&args.problem)?;
        let disc = Discretization::new(scenario.integrator, scenario.dt)?;
        let plant = robust_models::plants::build(
            &args.problem.model_name(),
            model.clone(),
            disc,
            &args.plant,
        )?;
        if let Some(dir) = &args.problem.out {
            std::fs::create_dir_all(dir).map_err(|source| CliError::CreateDir {
                path: dir.clone(),
                source,
            })?;
        }
        // The noise the evaluation draws is the noise the trajectory must withstand (the
        // propagated form's Sigma_w in episode 0).
        scenario.noise = evaluation_noise::<NX>(&scenario);
        let evaluation = MonteCarloSettings {
            samples: args.samples,
            seed: args.seed,
            noise: scenario.noise.clone(),
            saturation: saturation(&scenario, args.saturate),
            keep_samples: 0,
            ..MonteCarloSettings::default()
        };
        let mut settings = LearnSettings::new(evaluation);
        settings.episodes = args.episodes;
        settings.rollouts = args.rollouts;
        settings.confidence = args.confidence;
        settings.gp.inducing = args.inducing;
        settings.gp.min_length_scale = args.min_length_scale;
        settings.mean_derivatives = args.mean_derivatives.into();
        settings.history_covariance = args.history_covariance;
        settings.trust_region = args.trust_region;
        settings.tube = args.tube;
        settings.keep_gain = args.keep_gain;
        settings.deploy_unconverged = args.deploy_unconverged;
        let lqr = crate::evaluate::lqr_weights(&model, &scenario);
        println!("model        {}", args.problem.model_name());
        let described = plant.describe();
        println!(
            "plant        {}",
            if described.is_empty() && args.plant.is_empty() {
                "the model itself".to_string()
            } else {
                [args.plant.join(" "), described.join("; ")].join(" -> ")
            }
        );
        println!(
            "evaluation   {} samples, seed {}, noise {:?}",
            args.samples, args.seed, settings.evaluation.noise
        );
        let mut observer = Progress::new(!args.problem.quiet, NX);
        if args.problem.quiet {
            print_header(NX);
        }
        let learned = learn::run(
            &model,
            &plant,
            &scenario,
            &solver,
            &settings,
            &lqr,
            &mut observer,
        );
        observer.bar.finish_and_clear();
        let learned = learned?;
        let episodes: Vec<learn::Episode> =
            learned.episodes.iter().map(|e| e.record.clone()).collect();
        if let Some(path) = &args.problem.json {
            let report = LearnReport {
                model: args.problem.model_name(),
                plant: described,
                plant_options: args.plant.clone(),
                rollouts: args.rollouts,
                confidence: args.confidence,
                evaluation: settings.evaluation.clone(),
                episodes,
            };
            let mut text = serde_json::to_string_pretty(&report)
                .map_err(|e| std::io::Error::other(e.to_string()))?;
            text.push('\n');
            std::fs::write(path, text).map_err(|source| CliError::Write {
                path: path.clone(),
                source,
            })?;
            println!("report       {}", path.display());
        }
        if let Some(dir) = &args.problem.out {
            for file in figures(&model, dir, &scenario, &learned.episodes, args.confidence)? {
                println!("figure       {}", file.display());
            }
        }
        Ok(())
    }
}

/// The scenario's noise, or (without one) uniform noise of a fifth of the deviation
/// ellipsoid of the scenario's `S` ([`NoiseModel::within_ellipsoid`]; the identity when `S` is
/// absent or not positive definite).
fn evaluation_noise<const NX: usize>(scenario: &Scenario) -> NoiseModel {
    if scenario.noise != NoiseModel::None {
        return scenario.noise.clone();
    }
    let s = match &scenario.robust.s {
        Some(Weight::Diagonal(d)) => {
            nalgebra::DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(d))
        }
        Some(Weight::Full(rows)) => nalgebra::DMatrix::from_fn(NX, NX, |i, j| rows[i][j]),
        None => nalgebra::DMatrix::identity(NX, NX),
    };
    NoiseModel::within_ellipsoid(&s, 5.0)
        .or_else(|| NoiseModel::within_ellipsoid(&nalgebra::DMatrix::identity(NX, NX), 5.0))
        .unwrap_or_default()
}

fn saturation(scenario: &Scenario, saturate: bool) -> Saturation {
    if !saturate {
        return Saturation::None;
    }
    match (
        &scenario.bounds.control_lower,
        &scenario.bounds.control_upper,
    ) {
        (Some(lower), Some(upper)) => Saturation::Bounds {
            lower: lower.clone(),
            upper: upper.clone(),
        },
        _ => Saturation::ModelBounds,
    }
}

fn print_header(nx: usize) {
    println!();
    println!(
        "{:>7} {:<26} {:>8} {:>5} {:>13} {:>10} {:>10} {:>10} {:>7} {:>7} {:>7}  gain W ({nx} columns)",
        "episode",
        "status",
        "deployed",
        "iter",
        "objective",
        "closed",
        "open",
        "TVLQR",
        "points",
        "fit s",
        "solve s"
    );
}

fn print_row(e: &learn::Episode) {
    let gain: Vec<String> = e
        .gain
        .iter()
        .map(|row| {
            let v: Vec<String> = row.iter().map(|w| format!("{w:.3}")).collect();
            format!("[{}]", v.join(", "))
        })
        .collect();
    println!(
        "{:>7} {:<26} {:>8} {:>5} {:>13.6e} {:>10.5} {:>10.5} {:>10.5} {:>7} {:>7.2} {:>7.2}  {}",
        e.episode,
        e.status,
        if e.deployed { "yes" } else { "no" },
        e.iterations,
        e.objective,
        e.closed_loop_final_error,
        e.open_loop_final_error,
        e.tvlqr_final_error,
        e.data_points,
        e.fit_seconds,
        e.solve_seconds,
        gain.join(" ")
    );
    let list = |v: &[f64]| {
        let v: Vec<String> = v.iter().map(|e| format!("{e:.4}")).collect();
        format!("[{}]", v.join(", "))
    };
    println!(
        "{:>7} final |dx_i|: closed {}  open {}  TVLQR {}",
        "",
        list(&e.closed_loop_final_state_errors),
        list(&e.open_loop_final_state_errors),
        list(&e.tvlqr_final_state_errors)
    );
    let _ = std::io::stdout().flush();
}

/// The spinner on stderr (drawn only on a terminal) and the table rows on stdout; with a log,
/// each solve's iteration log before its episode's row, which then repeats the header.
struct Progress {
    bar: ProgressBar,
    phase: String,
    log: Option<LogWriter<std::io::Stdout>>,
    nx: usize,
}

impl Progress {
    fn new(log: bool, nx: usize) -> Self {
        let bar = ProgressBar::new_spinner().with_style(
            ProgressStyle::with_template("{spinner} {msg} ({elapsed})")
                .unwrap_or_else(|_| ProgressStyle::default_spinner()),
        );
        Progress {
            bar,
            phase: String::new(),
            log: log.then(|| LogWriter::new(std::io::stdout())),
            nx,
        }
    }
}

impl Observer for Progress {
    fn iteration(&mut self, r: &IterationRecord) -> ControlFlow<()> {
        if let Some(log) = &mut self.log {
            return self.bar.suspend(|| log.iteration(r));
        }
        self.bar.set_message(format!(
            "{}: iteration {:>4}  objective {:.6e}  inf_pr {:.1e}",
            self.phase, r.iter, r.objective, r.inf_pr
        ));
        self.bar.tick();
        ControlFlow::Continue(())
    }

    fn message(&mut self, line: &str) {
        if let Some(log) = &mut self.log {
            self.bar.suspend(|| log.message(line));
        }
    }
}

impl<const NX: usize, const NU: usize> LearnObserver<NX, NU> for Progress {
    fn solver(&mut self) -> &mut dyn Observer {
        self
    }

    fn phase(&mut self, episode: usize, phase: Phase) {
        self.phase = match phase {
            Phase::Rollouts => format!("episode {episode}: rollouts on the plant"),
            Phase::Fit(n) => format!("episode {episode}: fitting {n} transitions"),
            Phase::Solve => format!("episode {episode}: solving"),
            Phase::Evaluate => format!("episode {episode}: evaluating on the plant"),
        };
        if let (Phase::Solve, Some(log)) = (phase, &mut self.log) {
            // A fresh writer per solve, so each log starts with its own header.
            *log = LogWriter::new(std::io::stdout());
            self.bar.suspend(|| println!("\n{}", self.phase));
        }
        self.bar.set_message(self.phase.clone());
        self.bar.tick();
    }

    fn episode(&mut self, outcome: &EpisodeOutcome<NX, NU>) {
        let header = self.log.is_some();
        self.bar.suspend(|| {
            if header {
                print_header(self.nx);
            }
            print_row(&outcome.record)
        });
    }
}

/// The final errors over the episodes, and the learned ellipsoids' half-axes along the
/// trajectory (one panel per state, one curve per learning episode).
fn figures<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    dir: &std::path::Path,
    scenario: &Scenario,
    episodes: &[EpisodeOutcome<NX, NU>],
    confidence: f64,
) -> Result<Vec<PathBuf>, CliError> {
    let errors = BarFigure {
        title: "final tracking error on the plant over the episodes".into(),
        y_desc: "mean final |dx|".into(),
        categories: episodes
            .iter()
            .map(|e| format!("episode {}", e.record.episode))
            .collect(),
        series: vec![
            (
                "closed loop".into(),
                episodes
                    .iter()
                    .map(|e| e.record.closed_loop_final_error)
                    .collect(),
            ),
            (
                "open loop".into(),
                episodes
                    .iter()
                    .map(|e| e.record.open_loop_final_error)
                    .collect(),
            ),
            (
                "TVLQR".into(),
                episodes
                    .iter()
                    .map(|e| e.record.tvlqr_final_error)
                    .collect(),
            ),
        ],
    };
    let learned: Vec<&EpisodeOutcome<NX, NU>> =
        episodes.iter().filter(|e| e.s_stages.is_some()).collect();
    let mut written = Vec::new();
    for ext in ["svg", "png"] {
        let path = dir.join(format!("learn_errors.{ext}"));
        plot::bars(&errors, &path)?;
        written.push(path);
    }
    if learned.is_empty() {
        return Ok(written);
    }
    // Half-axis i of S_k = (c^2 Sigma_k)^-1 is c sigma_k,i = 1 / sqrt(S_k,ii).
    let half_axes = |e: &EpisodeOutcome<NX, NU>, i: usize| -> Vec<f64> {
        e.s_stages
            .iter()
            .flatten()
            .map(|w| match w {
                Weight::Diagonal(d) => 1.0 / d[i].sqrt(),
                Weight::Full(rows) => 1.0 / rows[i][i].sqrt(),
            })
            .collect()
    };
    let ellipsoids = CurveFigure {
        title: format!("learned ellipsoids S_k = (c^2 Sigma_k)^-1, c = {confidence}: half-axes"),
        dt: scenario.dt,
        y_desc: "c sigma_k".into(),
        labels: learned
            .iter()
            .map(|e| format!("episode {}", e.record.episode))
            .collect(),
        panels: model
            .model_info()
            .states
            .iter()
            .enumerate()
            .map(|(i, s)| {
                (
                    format!("{} [{}]", s.name, s.unit),
                    learned.iter().map(|e| half_axes(e, i)).collect(),
                )
            })
            .collect(),
    };
    for ext in ["svg", "png"] {
        let path = dir.join(format!("learn_ellipsoids.{ext}"));
        plot::curves(&ellipsoids, &path)?;
        written.push(path);
    }
    Ok(written)
}
