//! The one table of exit codes, for every subcommand.

use crate::procedure::record::Outcome;

/// How a command ended, as the shell sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExitStatus {
    /// 0: success; a procedure PASSed (or was MARGINAL or INFO).
    Ok,
    /// 1: a procedure ran and failed its limits.
    Fail,
    /// 2: bad input; the message names the file, the line and the key or column.
    BadInput,
    /// 3: aborted by the operator, a device error, a failed write (a full disk: the message
    /// names the file), or a check that failed.
    Device,
    /// 130 (128 + SIGINT): the second Ctrl-C, the emergency stop.
    Emergency,
}

impl ExitStatus {
    /// The process exit code.
    pub fn code(self) -> u8 {
        match self {
            ExitStatus::Ok => 0,
            ExitStatus::Fail => 1,
            ExitStatus::BadInput => 2,
            ExitStatus::Device => 3,
            ExitStatus::Emergency => 130,
        }
    }

    /// The exit status a procedure's outcome ends with.
    pub fn of_outcome(outcome: Outcome) -> Self {
        match outcome {
            Outcome::Pass | Outcome::Marginal | Outcome::Info => ExitStatus::Ok,
            Outcome::Fail => ExitStatus::Fail,
            // RUNNING is never a final outcome; a record left so did not finish.
            Outcome::Aborted | Outcome::Error | Outcome::Running => ExitStatus::Device,
        }
    }
}

impl From<ExitStatus> for std::process::ExitCode {
    fn from(s: ExitStatus) -> Self {
        std::process::ExitCode::from(s.code())
    }
}
