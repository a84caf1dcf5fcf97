//! Batch scripts for a Slurm job array: task K of an array `0-(N-1)` runs shard `K/N`, and a
//! merge job that starts once every task succeeded (`--dependency=afterok`) writes the study's
//! summary and plots. Re-submitting resumes: shards skip jobs whose results are valid.

use std::path::{Path, PathBuf};

/// What the scripts request and run.
#[derive(Debug, Clone, PartialEq)]
pub struct SlurmOptions {
    /// Array tasks N.
    pub shards: usize,
    /// Time limit of each task, Slurm's syntax (`HH:MM:SS`, `D-HH:MM:SS`, minutes).
    pub time: String,
    /// CPUs per task (also the optimizer's thread count).
    pub cpus: usize,
    /// Memory per task (`4G`), if any.
    pub mem: Option<String>,
    /// Partition, if any.
    pub partition: Option<String>,
    /// Account, if any.
    pub account: Option<String>,
    /// Time limit of the merge job.
    pub merge_time: String,
    /// The `ground` binary to run (absolute).
    pub ground: PathBuf,
    /// The study file (absolute).
    pub spec: PathBuf,
    /// The output folder (absolute).
    pub out: PathBuf,
    /// First characters of the study's hash, for the job names.
    pub tag: String,
}

/// The three scripts.
#[derive(Debug, Clone, PartialEq)]
pub struct Scripts {
    /// The job array (`sweep.sbatch`).
    pub array: String,
    /// The merge job (`merge.sbatch`).
    pub merge: String,
    /// Submits both (`submit.sh`).
    pub submit: String,
}

/// A word for a POSIX shell: single-quoted unless it is plain.
pub fn shell_word(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "/._-+=:,@%".contains(c))
    {
        s.to_owned()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

/// Whether `s` can stand in a `#SBATCH` line (Slurm does not unquote those).
pub fn sbatch_safe(s: &str) -> bool {
    !s.is_empty() && !s.chars().any(|c| c.is_whitespace() || "'\"\\".contains(c))
}

fn path(p: &Path) -> String {
    p.display().to_string()
}

/// The scripts of `o`; `slurm_dir` is where they and the tasks' logs go.
pub fn scripts(o: &SlurmOptions, slurm_dir: &Path) -> Scripts {
    let logs = path(slurm_dir);
    let ground = shell_word(&path(&o.ground));
    let spec = shell_word(&path(&o.spec));
    let out = shell_word(&path(&o.out));
    let mut common = String::new();
    if let Some(p) = &o.partition {
        common += &format!("#SBATCH --partition={p}\n");
    }
    if let Some(a) = &o.account {
        common += &format!("#SBATCH --account={a}\n");
    }
    let mem = o
        .mem
        .as_ref()
        .map_or_else(String::new, |m| format!("#SBATCH --mem={m}\n"));
    let array = format!(
        "#!/bin/bash\n\
         # fahex design study {tag}: task K of the array runs shard K/{n} of the study's jobs.\n\
         # Written by `ground sweep --emit-slurm`; submit with submit.sh beside it.\n\
         #SBATCH --job-name=sweep-{tag}\n\
         #SBATCH --array=0-{last}\n\
         #SBATCH --ntasks=1\n\
         #SBATCH --cpus-per-task={cpus}\n\
         #SBATCH --time={time}\n\
         {mem}{common}\
         #SBATCH --output={logs}/shard-%a.out\n\
         set -euo pipefail\n\
         export RAYON_NUM_THREADS=\"${{SLURM_CPUS_PER_TASK:-{cpus}}}\"\n\
         exec {ground} sweep {spec} --out {out} --shard \"$SLURM_ARRAY_TASK_ID/{n}\"\n",
        tag = o.tag,
        n = o.shards,
        last = o.shards - 1,
        cpus = o.cpus,
        time = o.time,
    );
    let merge = format!(
        "#!/bin/bash\n\
         # fahex design study {tag}: merges the array's results into summary.json, summary.txt\n\
         # and the plots. Submitted by submit.sh to start after every array task succeeded.\n\
         #SBATCH --job-name=merge-{tag}\n\
         #SBATCH --ntasks=1\n\
         #SBATCH --cpus-per-task=1\n\
         #SBATCH --time={time}\n\
         {common}\
         #SBATCH --output={logs}/merge-%j.out\n\
         set -euo pipefail\n\
         exec {ground} sweep merge {out}\n",
        tag = o.tag,
        time = o.merge_time,
    );
    let array_path = shell_word(&path(&slurm_dir.join("sweep.sbatch")));
    let merge_path = shell_word(&path(&slurm_dir.join("merge.sbatch")));
    let submit = format!(
        "#!/bin/sh\n\
         # Submits the study's job array, then the merge job to run after it\n\
         # (--dependency=afterok). Running it again resumes: valid results are kept.\n\
         # Prints ARRAY_JOB=ID and MERGE_JOB=ID.\n\
         set -eu\n\
         array=$(sbatch --parsable {array_path})\n\
         array=${{array%%;*}}\n\
         merge=$(sbatch --parsable --dependency=afterok:\"$array\" {merge_path})\n\
         merge=${{merge%%;*}}\n\
         echo \"ARRAY_JOB=$array\"\n\
         echo \"MERGE_JOB=$merge\"\n"
    );
    Scripts {
        array,
        merge,
        submit,
    }
}
