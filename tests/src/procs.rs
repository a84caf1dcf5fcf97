//! Child processes owned by a guard: stopped in order on request (SIGTERM, a grace period, then
//! SIGKILL) and killed when the guard drops, so nothing outlives a failed test.
//!
//! Each child gets its own process group (a terminal's Ctrl-C reaches only the parent, which
//! stops the children in order) and the parent-death signal SIGKILL (if the parent dies without
//! dropping its guards, the kernel ends the child). Linux-only, like the pseudo-terminal link.

use std::io::{self, BufRead, BufReader, Read};
use std::os::unix::process::CommandExt;
use std::process::{Child, Command, ExitStatus};
use std::sync::mpsc::{self, Receiver};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// A running child process that is killed when dropped.
#[derive(Debug)]
pub struct ChildGuard {
    name: String,
    child: Child,
    status: Option<ExitStatus>,
}

impl ChildGuard {
    /// Spawns `cmd` in its own process group with the parent-death signal set.
    pub fn spawn(name: &str, cmd: &mut Command) -> io::Result<Self> {
        cmd.process_group(0);
        // SAFETY: the closure runs in the forked child before exec and calls only prctl(2),
        // which is async-signal-safe; it touches no memory of the parent.
        unsafe {
            cmd.pre_exec(|| {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL as libc::c_ulong) != 0 {
                    return Err(io::Error::last_os_error());
                }
                Ok(())
            });
        }
        let child = cmd
            .spawn()
            .map_err(|e| io::Error::new(e.kind(), format!("cannot start {name}: {e}")))?;
        Ok(Self {
            name: name.to_string(),
            child,
            status: None,
        })
    }

    /// The program's name as given to [`ChildGuard::spawn`].
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The child, for its pipes.
    pub fn child_mut(&mut self) -> &mut Child {
        &mut self.child
    }

    /// The exit status if the child has ended (reaps it).
    pub fn try_status(&mut self) -> io::Result<Option<ExitStatus>> {
        if self.status.is_none() {
            self.status = self.child.try_wait()?;
        }
        Ok(self.status)
    }

    /// Sends `signal` unless the child has already ended.
    pub fn signal(&mut self, signal: libc::c_int) -> io::Result<()> {
        if self.try_status()?.is_some() {
            return Ok(());
        }
        let pid = libc::pid_t::try_from(self.child.id()).map_err(io::Error::other)?;
        // SAFETY: kill(2) on the pid of our own unreaped child, which cannot have been reused.
        if unsafe { libc::kill(pid, signal) } != 0 {
            return Err(io::Error::last_os_error());
        }
        Ok(())
    }

    /// Waits up to `timeout` for the child to end.
    pub fn wait_timeout(&mut self, timeout: Duration) -> io::Result<Option<ExitStatus>> {
        let end = Instant::now() + timeout;
        loop {
            if let Some(s) = self.try_status()? {
                return Ok(Some(s));
            }
            if Instant::now() >= end {
                return Ok(None);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Ends the child at once (SIGKILL) and reaps it.
    pub fn kill(&mut self) -> io::Result<ExitStatus> {
        self.signal(libc::SIGKILL)?;
        let s = self.child.wait()?;
        self.status = Some(s);
        Ok(s)
    }

    /// Asks the child to end (SIGTERM), waits up to `grace`, then kills it.
    pub fn stop(&mut self, grace: Duration) -> io::Result<ExitStatus> {
        self.signal(libc::SIGTERM)?;
        match self.wait_timeout(grace)? {
            Some(s) => Ok(s),
            None => self.kill(),
        }
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Ok(None) = self.try_status() {
            let _ = self.kill();
        }
    }
}

/// Sends each line of `input` to the returned channel from a background thread (closed at end
/// of input).
pub fn lines_of<R: Read + Send + 'static>(input: R) -> Receiver<String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(input).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

/// Collects everything `input` produces (e.g. a child's stderr) from a background thread.
#[derive(Debug)]
pub struct Collector {
    text: Arc<Mutex<String>>,
    thread: Option<JoinHandle<()>>,
}

impl Collector {
    /// Starts reading `input`; `echo` also copies each line to this process's stderr with the
    /// given prefix.
    pub fn start<R: Read + Send + 'static>(input: R, echo: Option<&str>) -> Self {
        let text = Arc::new(Mutex::new(String::new()));
        let t = text.clone();
        let prefix = echo.map(str::to_string);
        let thread = std::thread::spawn(move || {
            for line in BufReader::new(input).lines() {
                let Ok(line) = line else { break };
                if let Some(p) = &prefix {
                    eprintln!("{p}{line}");
                }
                if let Ok(mut s) = t.lock() {
                    s.push_str(&line);
                    s.push('\n');
                }
            }
        });
        Self {
            text,
            thread: Some(thread),
        }
    }

    /// What has been read so far.
    pub fn text(&self) -> String {
        self.text.lock().map(|s| s.clone()).unwrap_or_default()
    }

    /// Waits (up to `timeout`) for the end of input, then returns everything read.
    pub fn finish(&mut self, timeout: Duration) -> String {
        let end = Instant::now() + timeout;
        if let Some(h) = self.thread.take() {
            while !h.is_finished() && Instant::now() < end {
                std::thread::sleep(Duration::from_millis(10));
            }
            if h.is_finished() {
                let _ = h.join();
            }
        }
        self.text()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn alive(pid: u32) -> bool {
        // A reaped child's pid no longer exists (signal 0 only checks).
        // SAFETY: kill(2) with signal 0 sends nothing.
        unsafe { libc::kill(pid as libc::pid_t, 0) == 0 }
    }

    #[test]
    fn a_dropped_guard_kills_its_child() {
        let g = ChildGuard::spawn("sleep", Command::new("sleep").arg("30")).unwrap();
        let pid = g.pid();
        assert!(alive(pid));
        drop(g);
        assert!(!alive(pid));
    }

    #[test]
    fn stop_ends_a_child_with_sigterm_and_kill_one_that_ignores_it() {
        let mut g = ChildGuard::spawn("sleep", Command::new("sleep").arg("30")).unwrap();
        let s = g.stop(Duration::from_secs(5)).unwrap();
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(s.signal(), Some(libc::SIGTERM));
        // A shell that ignores SIGTERM is killed after the grace period.
        let mut g = ChildGuard::spawn(
            "sh",
            Command::new("sh").args(["-c", "trap '' TERM; sleep 30"]),
        )
        .unwrap();
        std::thread::sleep(Duration::from_millis(200));
        let s = g.stop(Duration::from_millis(300)).unwrap();
        assert_eq!(s.signal(), Some(libc::SIGKILL));
        assert!(g.wait_timeout(Duration::ZERO).unwrap().is_some());
    }

    #[test]
    fn lines_and_collected_output_arrive_whole() {
        let mut g = ChildGuard::spawn(
            "sh",
            Command::new("sh")
                .args(["-c", "echo one; echo two; echo err >&2"])
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped()),
        )
        .unwrap();
        let out = lines_of(g.child_mut().stdout.take().unwrap());
        let mut err = Collector::start(g.child_mut().stderr.take().unwrap(), None);
        let got: Vec<String> = out.iter().collect();
        assert_eq!(got, ["one", "two"]);
        assert_eq!(err.finish(Duration::from_secs(5)), "err\n");
        assert!(g
            .wait_timeout(Duration::from_secs(5))
            .unwrap()
            .unwrap()
            .success());
    }
}
