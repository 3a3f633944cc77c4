//! What a process is doing, from `/proc/<pid>/stat` and `/proc/<pid>/wchan`: the words of
//! a report about a peer that went silent (the runner's peer liveness) or a child that never
//! became ready (the launcher's start handshake). Linux only; where `/proc` cannot be read
//! the condition is `unknown`.

/// A process's scheduler state, classified.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProcCondition {
    /// `stopped` (SIGSTOP, SIGTSTP: job control), `traced` (stopped by a debugger),
    /// `blocked-io` (uninterruptible sleep, usually disk or a hung file system), `sleeping`
    /// (blocked in a system call: waiting on something), `running` (on a CPU or runnable:
    /// busy, e.g. a long computation or a loop), `zombie` (exited, not yet reaped), `gone`
    /// (no such process), `unknown`.
    pub class: &'static str,
    /// The `/proc` facts behind it: `state T, wchan do_signal_stop`.
    pub detail: String,
}

impl ProcCondition {
    fn new(class: &'static str, detail: impl Into<String>) -> Self {
        ProcCondition {
            class,
            detail: detail.into(),
        }
    }

    /// `stopped (pid 123: state T, wchan do_signal_stop)`.
    pub fn describe(&self, pid: u32) -> String {
        format!("{} (pid {pid}: {})", self.class, self.detail)
    }
}

/// The condition of process `pid` now.
pub fn condition(pid: u32) -> ProcCondition {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return ProcCondition::new("gone", "no such process");
    };
    // pid (comm) state ...: the command may hold spaces and parentheses.
    let Some(state) = stat
        .rfind(')')
        .and_then(|i| stat[i + 1..].split_whitespace().next())
        .and_then(|s| s.chars().next())
    else {
        return ProcCondition::new("unknown", format!("unreadable /proc/{pid}/stat"));
    };
    let wchan = std::fs::read_to_string(format!("/proc/{pid}/wchan"))
        .ok()
        .map(|w| w.trim().to_string())
        .filter(|w| !w.is_empty() && w != "0");
    let detail = match &wchan {
        Some(w) => format!("state {state}, wchan {w}"),
        None => format!("state {state}"),
    };
    let class = match state {
        'T' => "stopped",
        't' => "traced",
        'D' => "blocked-io",
        'S' | 'I' => "sleeping",
        'R' => "running",
        'Z' | 'X' | 'x' => "zombie",
        _ => "unknown",
    };
    ProcCondition::new(class, detail)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A stopped child reads as stopped, a sleeping one as sleeping, a reaped one as gone.
    #[test]
    fn a_stopped_a_sleeping_and_a_gone_process_are_told_apart() {
        let mut child = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .unwrap();
        let pid = child.id();
        let until = |class: &str| {
            // The child reaches the state after it is signalled: wait for it, not for a time.
            for _ in 0..2000 {
                if condition(pid).class == class {
                    return true;
                }
                std::thread::sleep(std::time::Duration::from_millis(5));
            }
            false
        };
        assert!(until("sleeping"), "{:?}", condition(pid));
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(pid as i32, libc::SIGSTOP) };
        assert!(until("stopped"), "{:?}", condition(pid));
        assert!(
            condition(pid)
                .describe(pid)
                .starts_with(&format!("stopped (pid {pid}: state T"))
        );
        child.kill().unwrap();
        child.wait().unwrap();
        assert_eq!(condition(pid).class, "gone");
    }
}
