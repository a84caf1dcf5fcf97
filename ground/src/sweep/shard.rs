//! Shards: `K/N` runs the jobs whose index `i` (in the study's order) has `i mod N = K`.
//!
//! Round-robin keeps neighbouring jobs (which differ in the fastest lists, seeds first) on
//! different shards, so the shards get similar work, and the assignment depends only on the
//! index and N: any shard can be run, re-run or resumed anywhere.

use std::fmt;
use std::str::FromStr;

/// Shard `index` of `count` (0 ≤ index < count).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// K, 0-based (Slurm's `$SLURM_ARRAY_TASK_ID` for an array `0-(N-1)`).
    pub index: usize,
    /// N ≥ 1.
    pub count: usize,
}

impl Shard {
    /// Shard `index` of `count`, or why not.
    pub fn new(index: usize, count: usize) -> Result<Self, String> {
        if count == 0 {
            return Err("N must be at least 1".into());
        }
        if index >= count {
            return Err(format!(
                "shard index {index} is out of range 0..{count} (K runs from 0 to N-1)"
            ));
        }
        Ok(Shard { index, count })
    }

    /// Whether job `job` belongs to this shard.
    pub fn owns(&self, job: usize) -> bool {
        job % self.count == self.index
    }

    /// The indices of this shard's jobs among `jobs` jobs, ascending.
    pub fn jobs(&self, jobs: usize) -> impl Iterator<Item = usize> {
        (self.index..jobs).step_by(self.count)
    }
}

impl FromStr for Shard {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let (k, n) = s
            .split_once('/')
            .ok_or_else(|| format!("`{s}`: expected K/N, e.g. 0/4"))?;
        let k: usize = k
            .trim()
            .parse()
            .map_err(|_| format!("`{s}`: K is not a whole number"))?;
        let n: usize = n
            .trim()
            .parse()
            .map_err(|_| format!("`{s}`: N is not a whole number"))?;
        Shard::new(k, n).map_err(|e| format!("`{s}`: {e}"))
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}
