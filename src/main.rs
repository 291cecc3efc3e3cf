//! The `hec` command line: argument parsing and dispatch only.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use hec::experiments::ExperimentArgs;
use hec::{bench, embedded};
use std::path::PathBuf;

/// Hierarchical Episodic Control (OptionEM): train, serve and measure.
#[derive(Parser, Debug)]
#[command(name = "hec", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Train in the embedded mode: actor, memory and learner in one process.
    Train(TrainArgs),
    /// Run the paper's experiments over many seeds and write results, CSVs and plots.
    Experiment(ExperimentArgs),
    /// Serve the episodic memory over gRPC (hec.v1.Memory, health, reflection).
    MemoryServer(MemoryServerArgs),
    /// Train against a memory server over gRPC and serve parameters (hec.v1.Params).
    Learner(LearnerArgs),
    /// Run environments that act with the learner's parameters and push to a memory server.
    Actor(ActorCliArgs),
    /// Print memory contents and stats from a running memory server.
    Query(QueryArgs),
    /// Draw a tracking environment: the world from above and the camera's view (PNG), and an
    /// episode of a scripted follower as an animated GIF.
    Render {
        /// The tracking variant.
        #[arg(long, default_value = "tracking-s1sp1")]
        env: String,
        /// Seed of the episode.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Most steps drawn in the GIF.
        #[arg(long, default_value_t = 120)]
        steps: usize,
        /// The testing conditions (speeds in 0.5–1.0 m/s, fixed walls and light) instead of
        /// training's.
        #[arg(long)]
        testing: bool,
        /// Output directory.
        #[arg(long, default_value = "tracking-render")]
        out: PathBuf,
    },
    /// Run a trained agent's episodes without training and print mean (sd) return and steps,
    /// success rate and option use as JSON.
    Eval {
        /// The acting parameters (`acting.json` from `hec train` or `hec learner --out`), a
        /// learner checkpoint (`learner-*.ckpt`) or a checkpoint directory.
        #[arg(long)]
        checkpoint: PathBuf,
        /// Episodes to run.
        #[arg(long, default_value_t = 20)]
        episodes: usize,
        #[command(flatten)]
        run_config: hec::ConfigArgs,
        /// Seed of the environment and the acting generator.
        #[arg(long, default_value_t = 12_345)]
        seed: u64,
        /// Act greedily: the best option by its value (no ε) and the most probable (or
        /// noiseless) action; terminations still drawn from β.
        #[arg(long)]
        greedy: bool,
        /// Draw the episodes into this animated GIF: the agent's path, coloured by option,
        /// frame by frame (Four Rooms and the point mazes).
        #[arg(long, value_name = "OUT.gif")]
        render: Option<PathBuf>,
    },
    /// Print the whole configuration a run would use (the algorithm's defaults on the
    /// environment, overridden by --config), as TOML every process and the Python actor read.
    Config {
        #[command(flatten)]
        run_config: hec::ConfigArgs,
        /// Print instead, as JSON, what a memory server of this configuration needs: bytes
        /// per transition, table, snapshot image, peak and recommended container memory,
        /// and bounds of its recovery and final-snapshot times (for the manifests).
        #[arg(long)]
        resources: bool,
        /// With --resources: the memory server's --snapshot-every (the log replayed at
        /// recovery holds up to this many transitions).
        #[arg(long, default_value_t = 1_000_000)]
        snapshot_every: u64,
    },
    /// Archive a memory server's data directory (rename it to `<dir>.archived-<unix
    /// seconds>`), so that a memory of another shape can start there. Refused while a server
    /// holds the directory.
    MemoryReset {
        /// The data directory (the memory server's --data-dir).
        #[arg(long, env = "HEC_DATA_DIR")]
        data_dir: PathBuf,
    },
    /// Ask a memory server or learner whether it is serving (the standard gRPC health
    /// service); exits 0 when it is (container health checks).
    Health {
        /// The server.
        #[arg(long, default_value = "http://127.0.0.1:50051")]
        addr: String,
        /// Seconds to wait for an answer.
        #[arg(long, default_value_t = 3.0)]
        timeout: f64,
        /// Clients: PEM certificate of the CA to trust (the server speaks TLS).
        #[arg(long, env = "HEC_TLS_CA")]
        tls_ca: Option<PathBuf>,
        /// Clients: the name the server's certificate must carry.
        #[arg(long, env = "HEC_TLS_DOMAIN")]
        tls_domain: Option<String>,
    },
    /// Benchmarks, written as JSON under docs/bench/.
    Bench {
        #[command(subcommand)]
        what: bench::BenchCommand,
    },
}

#[derive(clap::Args, Debug)]
struct TrainArgs {
    #[command(flatten)]
    run_config: hec::ConfigArgs,
    /// Master seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Episodes (overrides the config).
    #[arg(long)]
    episodes: Option<usize>,
    /// Use the environment's fixed options (Sutton's hallway options).
    #[arg(long)]
    fixed_options: bool,
    /// Output directory for metrics.csv and checkpoint.json.
    #[arg(long, default_value = "runs/train")]
    out: PathBuf,
    /// Hide the progress bar.
    #[arg(long)]
    no_progress: bool,
    /// TensorBoard event files go here (default: `<out>/tensorboard`; `tensorboard --logdir`
    /// reads them).
    #[arg(long)]
    tensorboard: Option<PathBuf>,
    /// Write no TensorBoard event files.
    #[arg(long, conflicts_with = "tensorboard")]
    no_tensorboard: bool,
}

#[derive(clap::Args, Debug)]
struct MemoryServerArgs {
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1:50051")]
    listen: std::net::SocketAddr,
    #[command(flatten)]
    run_config: hec::ConfigArgs,
    /// Serve Prometheus metrics on this address (GET /metrics).
    #[arg(long)]
    metrics: Option<std::net::SocketAddr>,
    /// Also take chunks over iceoryx2 shared memory (actors on this host, `--transport shm`).
    #[command(flatten)]
    shm: hec::distributed::ShmArgs,
    #[command(flatten)]
    security: hec::security::SecurityArgs,
    #[command(flatten)]
    persist: hec::security::PersistArgs,
}

#[derive(clap::Args, Debug)]
struct LearnerArgs {
    #[command(flatten)]
    run: hec::distributed::LearnerOptions,
    #[command(flatten)]
    run_config: hec::ConfigArgs,
}

#[derive(clap::Args, Debug)]
struct ActorCliArgs {
    #[command(flatten)]
    run: hec::distributed::ActorArgs,
    #[command(flatten)]
    run_config: hec::ConfigArgs,
}

#[derive(clap::Args, Debug)]
struct QueryArgs {
    /// The memory server.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    addr: String,
    #[command(flatten)]
    security: hec::security::ClientArgs,
    #[command(subcommand)]
    what: QueryCommand,
}

#[derive(Subcommand, Debug)]
enum QueryCommand {
    /// Size, capacity, rates, re-plans, option usage.
    Stats,
    /// One trajectory with its planned returns.
    Trajectory {
        /// Trajectory id.
        id: u64,
    },
    /// The k trajectories with the highest stored reward.
    TopK {
        /// How many.
        #[arg(default_value_t = 10)]
        k: u32,
    },
    /// A page of trajectories, newest first.
    List {
        /// Only trajectories in which this option ran.
        #[arg(long)]
        option: Option<u32>,
        /// Lowest total reward.
        #[arg(long)]
        min_reward: Option<f64>,
        /// Highest total reward.
        #[arg(long)]
        max_reward: Option<f64>,
        /// Page size.
        #[arg(long, default_value_t = 20)]
        page_size: u32,
        /// Token printed with the previous page.
        #[arg(long, default_value = "")]
        page_token: String,
    },
    /// The k stored transitions nearest to a state (comma-separated floats).
    Nearest {
        /// The state.
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        obs: Vec<f32>,
        /// How many.
        #[arg(long, default_value_t = 5)]
        k: u32,
    },
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("Error: {}", hec::error_report(&e));
            // With RUST_BACKTRACE=1, where the error arose (as anyhow's own report shows it).
            let trace = e.backtrace();
            if trace.status() == std::backtrace::BacktraceStatus::Captured {
                eprintln!("\nStack backtrace:\n{trace}");
            }
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match cli.command {
        Command::Train(args) => train(args),
        Command::Experiment(args) => hec::experiments::run(args),
        Command::MemoryServer(args) => {
            let cfg = args.run_config.load()?;
            hec::serve::memory_server(
                &cfg,
                args.listen,
                args.metrics,
                args.shm.namespace(),
                &args.security,
                &args.persist,
            )
        }
        Command::Learner(args) => {
            let cfg = args.run_config.load()?;
            hec::distributed::learner(&cfg, &args.run)
        }
        Command::Actor(args) => {
            let cfg = args.run_config.load()?;
            hec::distributed::actor(&cfg, &args.run)
        }
        Command::Config {
            run_config,
            resources: true,
            snapshot_every,
        } => {
            let cfg = run_config.load()?;
            let spec = hec::env_spec(&cfg)?;
            let memory = hec::embedded::memory_service_config(&cfg, &spec).memory;
            let out = serde_json::json!({
                "memory_capacity": memory.capacity,
                "obs_dim": memory.obs_dim,
                "action_dim": memory.action_dim,
                "memory_server": memory.footprint(snapshot_every),
            });
            println!("{}", serde_json::to_string_pretty(&out)?);
            Ok(())
        }
        Command::MemoryReset { data_dir } => {
            let to = hec_memory::persist::archive(&data_dir)?;
            println!("{}", to.display());
            Ok(())
        }
        Command::Config { run_config, .. } => {
            let cfg = run_config.load()?;
            print!(
                "{}",
                toml::to_string(&cfg).context("writing the configuration as TOML")?
            );
            Ok(())
        }
        Command::Eval {
            checkpoint,
            episodes,
            run_config,
            seed,
            greedy,
            render,
        } => {
            let cfg = run_config.load()?;
            cfg.validate()?;
            let options = hec::eval::EvalOptions {
                episodes,
                seed,
                greedy,
                render,
            };
            let summary = hec::eval::run(&cfg, &checkpoint, &options)?;
            println!("{}", serde_json::to_string_pretty(&summary)?);
            Ok(())
        }
        Command::Render {
            env,
            seed,
            steps,
            testing,
            out,
        } => {
            let base = hec_core::env::TrackingConfig::default();
            let cfg = if testing { base.testing() } else { base };
            let r = hec::render::tracking(&env, cfg, seed, steps, &out)?;
            for f in &r.files {
                println!("wrote {}", f.display());
            }
            println!("episode: {} steps, ending {:?}", r.steps, r.ending);
            Ok(())
        }
        Command::Query(args) => {
            use hec::query::Query;
            let q = match args.what {
                QueryCommand::Stats => Query::Stats,
                QueryCommand::Trajectory { id } => Query::Trajectory(id),
                QueryCommand::TopK { k } => Query::TopK(k),
                QueryCommand::List {
                    option,
                    min_reward,
                    max_reward,
                    page_size,
                    page_token,
                } => Query::List {
                    option,
                    min_reward,
                    max_reward,
                    page_size,
                    page_token,
                },
                QueryCommand::Nearest { obs, k } => Query::Nearest(obs, k),
            };
            let out = hec::query::run(&args.addr, q, &args.security.reader()?)?;
            // A reader that stops early (`| head`, `| grep -q`) is not an error.
            use std::io::Write;
            match writeln!(std::io::stdout().lock(), "{out}") {
                Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
                r => Ok(r?),
            }
        }
        Command::Health {
            addr,
            timeout,
            tls_ca,
            tls_domain,
        } => {
            hec::query::health(
                &addr,
                timeout,
                &hec_proto::security::ClientSecurity {
                    token: None,
                    tls_ca,
                    tls_domain,
                },
            )?;
            println!("SERVING");
            Ok(())
        }
        Command::Bench { what } => bench::run(what),
    }
}

fn train(args: TrainArgs) -> Result<()> {
    let mut cfg = args.run_config.load()?;
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    if let Some(e) = args.episodes {
        cfg.train.episodes = e;
    }
    if args.fixed_options {
        cfg.use_fixed_options();
    }
    cfg.validate()?;
    tracing::info!(algo = %cfg.algo.name, env = %cfg.env.name, seed = cfg.seed, episodes = cfg.train.episodes, "training");
    let res = embedded::run(
        &cfg,
        &embedded::RunOptions {
            out_dir: Some(args.out.clone()),
            progress: !args.no_progress,
            tensorboard: (!args.no_tensorboard).then(|| {
                args.tensorboard
                    .clone()
                    .unwrap_or_else(|| args.out.join("tensorboard"))
            }),
        },
    )?;
    let last: Vec<f64> = res
        .episodes
        .iter()
        .rev()
        .take(100)
        .map(|e| e.steps as f64)
        .collect();
    let mean = last.iter().sum::<f64>() / last.len().max(1) as f64;
    println!(
        "trained {} on {}: {} episodes, {} steps in {:.1}s; mean steps per episode over the last {}: {:.1}; learner steps {}, re-plans {}; wrote {}",
        cfg.algo.name,
        cfg.env.name,
        res.episodes.len(),
        res.actor.steps,
        res.seconds,
        last.len(),
        mean,
        res.learner.steps,
        res.memory.replans,
        args.out.display()
    );
    Ok(())
}
