//! The command line, as clap derive types. Each subcommand's `--help` shows an example.

use std::path::PathBuf;

use clap::{Parser, Subcommand, ValueEnum};

/// Declarative research pipelines of content-hashed stages.
///
/// Exit codes: 0 success, 1 a stage failed, 2 invalid pipeline or usage, 101 internal error.
#[derive(Debug, Parser)]
#[command(
    name = "pipeline",
    version,
    after_help = "Examples:\n  pipeline run pipelines/grasp.yaml\n  pipeline run pipelines/grasp.yaml --set pg.iterations=800\n  pipeline status pipelines/grasp.yaml\n  pipeline dag pipelines/grasp.yaml --format mermaid\n  pipeline report pipelines/quick.yaml -o report.html\n  pipeline run pipelines/quick-seeds.yaml --executor slurm --cache-dir /shared/cache\n  pipeline run pipelines/grasp.yaml --remote s3://lab-cache/pipeline\n\n`pipeline run --help` says what happens on a cluster and with a remote cache."
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// Options shared by the commands that use the cache.
#[derive(Debug, clap::Args)]
pub struct CacheArgs {
    /// The cache directory [default: $PIPELINE_CACHE_DIR, else .pipeline in the current directory]
    #[arg(long, value_name = "DIR")]
    pub cache_dir: Option<PathBuf>,
    /// A remote cache shared between machines, behind the local one [default:
    /// $PIPELINE_REMOTE]: what is missing here is fetched from it (verified) rather than
    /// recomputed, and what is computed goes up before the run succeeds. Endpoint, region and
    /// credentials come from the AWS variables (AWS_ENDPOINT, AWS_REGION, AWS_ACCESS_KEY_ID,
    /// AWS_SECRET_ACCESS_KEY; AWS_ALLOW_HTTP=true for a plain-HTTP server)
    #[arg(long, value_name = "s3://BUCKET/PREFIX")]
    pub remote: Option<String>,
}

/// Parameter overrides.
#[derive(Debug, clap::Args)]
pub struct SetArgs {
    /// Override a parameter: `stage.param=value` (nested with dots; the value is YAML); one
    /// instance of a sweep: `stage@seed=3.param=value`; a sweep's axis: `stage.matrix.seed=[1,2,3]`
    #[arg(long = "set", value_name = "STAGE.PARAM=VALUE")]
    pub set: Vec<String>,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run what is stale, reuse the rest, write `outputs:`
    #[command(
        after_help = "Examples:\n  pipeline run pipelines/quick.yaml\n  pipeline run pipelines/grasp.yaml --set pg.iterations=800 --jobs 4\n  pipeline run pipelines/grasp.yaml --only gan --json\n  pipeline run pipelines/quick-seeds.yaml --set gan.matrix.seed=[1,2,3,4,5]\n  pipeline run pipelines/quick-seeds.yaml --only 'pg@seed=2'\n  pipeline run pipelines/quick-seeds.yaml --executor slurm --cache-dir /shared/cache\n  pipeline run pipelines/grasp.yaml --remote s3://lab-cache/pipeline\n\nWith a remote cache (--remote): a result missing here and present there is downloaded, verified against its digest and used; a computed result goes up (objects first, create-only puts) before the run reports success; a lease object in the remote cache keeps two machines from computing one key at once; when everything is here, nothing is asked of the remote.\n\nOn a cluster (--executor slurm): stages whose inputs are ready are submitted with sbatch (a job array when several are ready together), this process follows them and prints the same progress and --json events; a failed job fails its stage with the job id and the end of its output; a job lost to a node failure or preemption is submitted once more; Ctrl-C cancels the run's jobs; a run started again after this process was killed reattaches to its jobs still queued or running."
    )]
    Run {
        /// The pipeline file (YAML)
        file: PathBuf,
        #[command(flatten)]
        set: SetArgs,
        /// Run only this stage (every instance of it, or one: `gan@seed=3`) and what it depends on
        /// (repeatable)
        #[arg(long, value_name = "STAGE")]
        only: Vec<String>,
        /// Recompute this stage (or instance) even when it is cached (repeatable)
        #[arg(long, value_name = "STAGE")]
        force: Vec<String>,
        /// Stages run at once, and threads for their inner parallelism [default: the number of
        /// cores]
        #[arg(long, short = 'j', value_name = "N")]
        jobs: Option<usize>,
        /// Say what would run, run nothing
        #[arg(long)]
        dry_run: bool,
        /// Seconds between the saves that let an interrupted long stage (training) resume
        /// where it stopped on the next run, with the same result; 0 saves after every step
        #[arg(long, value_name = "SECONDS", default_value_t = 300)]
        save_every: u64,
        /// One JSON object per event on stdout
        #[arg(long)]
        json: bool,
        /// No progress on stderr (errors still print). Without `-q`, progress is bars on a
        /// terminal and one line per stage event (start, ran, failed, wrote) in a log
        #[arg(long, short = 'q')]
        quiet: bool,
        /// Where stages run: `local` (a thread pool here) or `slurm` (one `sbatch` job per
        /// ready stage, job arrays for stages ready together; the cache folder must be one every
        /// node sees; per-stage `resources:` in the pipeline file)
        #[arg(long, value_enum, default_value_t = ExecutorKind::Local)]
        executor: ExecutorKind,
        /// With `--executor slurm`: the folder for job files, job ids and job output, seen by
        /// every node [default: beside the cache, `<cache-dir>-slurm`]
        #[arg(long, value_name = "DIR")]
        slurm_dir: Option<PathBuf>,
        #[command(flatten)]
        cache: CacheArgs,
    },
    /// Run one stage job on a cluster node (what `--executor slurm` submits)
    #[command(
        hide = true,
        after_help = "Examples:\n  pipeline worker .pipeline-slurm/jobs/KEY.job.json\n  pipeline worker --list .pipeline-slurm/jobs/KEY.list   (in a job array: line $SLURM_ARRAY_TASK_ID)"
    )]
    Worker {
        /// The job file the controller wrote
        file: Option<PathBuf>,
        /// A list of job files, one per line: run line $SLURM_ARRAY_TASK_ID
        #[arg(long, value_name = "LIST", conflicts_with = "file")]
        list: Option<PathBuf>,
    },
    /// Each stage fresh or stale, with the reasons
    #[command(
        after_help = "Example:\n  pipeline status pipelines/grasp.yaml --set pg.iterations=800"
    )]
    Status {
        /// The pipeline file (YAML)
        file: PathBuf,
        #[command(flatten)]
        set: SetArgs,
        /// `{"stages":[{"name","fresh","reasons"}]}` on stdout
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        cache: CacheArgs,
    },
    /// Validate a pipeline without running it
    #[command(after_help = "Example:\n  pipeline check pipelines/grasp.yaml")]
    Check {
        /// The pipeline file (YAML)
        file: PathBuf,
        #[command(flatten)]
        set: SetArgs,
    },
    /// Print the stage graph (the instances of a sweep grouped by their stage)
    #[command(
        after_help = "Examples:\n  pipeline dag pipelines/grasp.yaml --format mermaid\n  pipeline dag pipelines/quick-seeds.yaml --format dot | dot -Tsvg > dag.svg"
    )]
    Dag {
        /// The pipeline file (YAML)
        file: PathBuf,
        #[arg(long, value_enum, default_value_t = DagFormat::Text)]
        format: DagFormat,
    },
    /// Copy one artifact out of the cache (Parquet; CSV when PATH ends in .csv; files as they are;
    /// meshes as OBJ/PLY/STL files with --mesh-format)
    #[command(
        after_help = "Examples:\n  pipeline export pipelines/grasp.yaml quality_pg.scores -o scores.parquet\n  pipeline export pipelines/grasp.yaml mesh_pg.meshes --mesh-format obj -o meshes/\n  pipeline export pipelines/quick-seeds.yaml 'quality_pg@seed=3.scores' -o seed3.parquet\n  pipeline export pipelines/quick-seeds.yaml 'quality_pg.scores[*]' -o all.csv"
    )]
    Export {
        /// The pipeline file (YAML)
        file: PathBuf,
        /// `stage.port`; one instance of a sweep: `stage@seed=3.port`; every instance in one
        /// table with the axis columns: `stage.port[*]`
        artifact: String,
        #[arg(short = 'o', long = "output", value_name = "PATH")]
        output: PathBuf,
        /// Write a `meshes` artifact as one file per mesh (obj, ply or stl) into the folder PATH,
        /// for trimesh, MeshLab or Blender
        #[arg(long, value_name = "FORMAT")]
        mesh_format: Option<String>,
        #[command(flatten)]
        set: SetArgs,
        #[command(flatten)]
        cache: CacheArgs,
    },
    /// Write one self-contained HTML file about the pipeline's state in the cache: the graph,
    /// every stage's state and why, parameters, inputs and outputs, figures, tables and
    /// training curves
    #[command(
        after_help = "Examples:\n  pipeline report pipelines/quick.yaml -o report.html\n  pipeline report pipelines/grasp.yaml --set pg.iterations=800 -o grasp-800.html"
    )]
    Report {
        /// The pipeline file (YAML)
        file: PathBuf,
        #[arg(short = 'o', long = "output", value_name = "PATH")]
        output: PathBuf,
        #[command(flatten)]
        set: SetArgs,
        #[command(flatten)]
        cache: CacheArgs,
    },
    /// The stage kinds, their ports, parameters, defaults and docs
    #[command(after_help = "Examples:\n  pipeline stages\n  pipeline stages voxelize --json")]
    Stages {
        kind: Option<String>,
        #[arg(long)]
        json: bool,
    },
    /// Run one stage kind on files, outside any pipeline and cache
    #[command(
        after_help = "Example:\n  pipeline exec remesh --input voxels=samples.parquet --set smoothing=5 --out out/"
    )]
    Exec {
        kind: String,
        /// `PORT=FILE` (a Parquet file for tables, the file itself otherwise; repeatable)
        #[arg(long = "input", value_name = "PORT=FILE")]
        inputs: Vec<String>,
        /// `param=value` (nested with dots; the value is YAML)
        #[arg(long = "set", value_name = "PARAM=VALUE")]
        set: Vec<String>,
        /// The seed
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Where each output port is written (`PORT.parquet`, or the file's extension)
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
    /// Rehash every object and partial state in the cache and check every entry
    #[command(after_help = "Example:\n  pipeline verify --cache-dir .pipeline")]
    Verify {
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        cache: CacheArgs,
    },
    /// Delete what no current stage of the given pipelines reaches (with --remote: in the
    /// remote cache too)
    #[command(
        after_help = "Examples:\n  pipeline gc --dry-run pipelines/grasp.yaml pipelines/components.yaml\n  pipeline gc pipelines/grasp.yaml --remote s3://lab-cache/pipeline\n\nWith --remote, the remote cache loses every entry that no given pipeline reaches, then every object that no remaining entry names and that is older than --grace (an upload whose entry is still to come)."
    )]
    Gc {
        /// The pipeline files (YAML) whose stages keep their results
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Report what would be deleted, delete nothing
        #[arg(long)]
        dry_run: bool,
        /// With --remote: keep unnamed remote objects younger than this many seconds
        #[arg(long, value_name = "SECONDS", default_value_t = 3600)]
        grace: u64,
        #[command(flatten)]
        cache: CacheArgs,
    },
    /// Upload the cached results of the given pipelines (every entry they reach that is here
    /// and not in the remote cache, with its objects)
    #[command(
        after_help = "Example:\n  pipeline push pipelines/grasp.yaml --remote s3://lab-cache/pipeline\n\nObjects go up before their entry, with create-only puts (an object another machine stored already is left as it is); large objects as multipart uploads, visible only once complete."
    )]
    Push {
        /// The pipeline files (YAML) whose results go up
        #[arg(required = true)]
        files: Vec<PathBuf>,
        #[command(flatten)]
        set: SetArgs,
        #[command(flatten)]
        cache: CacheArgs,
    },
    /// Download the results of the given pipelines that the remote cache has and this one lacks
    /// (every object verified against its digest)
    #[command(
        after_help = "Example:\n  pipeline pull pipelines/grasp.yaml --remote s3://lab-cache/pipeline\n\nA remote object whose bytes do not match its digest is fetched again, then deleted from the remote cache; its stage is then stale here and the next run recomputes it."
    )]
    Pull {
        /// The pipeline files (YAML) whose results come down
        #[arg(required = true)]
        files: Vec<PathBuf>,
        #[command(flatten)]
        set: SetArgs,
        #[command(flatten)]
        cache: CacheArgs,
    },
}

/// Where `run` runs stages.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ExecutorKind {
    Local,
    Slurm,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum DagFormat {
    Text,
    Dot,
    Mermaid,
}
