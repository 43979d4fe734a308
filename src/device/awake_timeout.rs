//! Timeouts that count only the time this process was awake to see the silence.
//!
//! A device timeout says "the device did not answer within T". On a loaded host the process
//! itself may not run for hundreds of milliseconds; a wall-clock deadline then expires while
//! nobody was listening, and the answer, already waiting in the kernel's buffer, is taken for
//! silence. [`within_awake`] waits in short ticks and counts a tick that fired late (the
//! process was descheduled) as at most two ticks, so the limit is reached only after `limit`
//! of time during which the process was actually running and waiting.

use std::future::Future;
use std::time::Duration;
use tokio::time::Instant;

/// Length of one waiting tick.
const TICK: Duration = Duration::from_millis(10);

/// The wait ran for `limit` of awake time without `fut` completing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AwakeTimeout {
    /// Wall time actually waited (≥ the limit; more when the host was overloaded).
    pub wall: Duration,
}

/// Run `fut` until it completes, or fail after `limit` of awake waiting (see the module doc).
/// `fut` is always polled before the clock is looked at, so an answer that is ready when the
/// process wakes up wins over the timeout.
pub async fn within_awake<F: Future>(limit: Duration, fut: F) -> Result<F::Output, AwakeTimeout> {
    tokio::pin!(fut);
    let start = Instant::now();
    let mut awake = Duration::ZERO;
    let mut last = start;
    loop {
        let tick = TICK
            .min(limit.saturating_sub(awake))
            .max(Duration::from_millis(1));
        tokio::select! {
            biased;
            v = &mut fut => return Ok(v),
            () = tokio::time::sleep(tick) => {
                let now = Instant::now();
                awake += (now - last).min(tick * 2);
                last = now;
                if awake >= limit {
                    return Err(AwakeTimeout { wall: now - start });
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn silence_times_out_after_the_limit() {
        let t0 = std::time::Instant::now();
        let r = within_awake(Duration::from_millis(100), std::future::pending::<()>()).await;
        assert!(r.is_err());
        assert!(t0.elapsed() >= Duration::from_millis(100));
    }

    #[tokio::test]
    async fn an_answer_wins() {
        let r = within_awake(Duration::from_millis(500), async {
            tokio::time::sleep(Duration::from_millis(20)).await;
            7
        })
        .await;
        assert_eq!(r, Ok(7));
    }

    /// A stall of the waiting thread (another task blocks it for 3× the limit) is not counted
    /// as silence: an answer 50 ms after the stall is taken, where a wall-clock timeout of the
    /// same limit would have given up (checked too).
    #[tokio::test]
    async fn a_stall_of_this_process_does_not_count() {
        async fn answer_after_a_stall(awake: bool) -> bool {
            let (tx, rx) = tokio::sync::oneshot::channel::<u8>();
            let answer = std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(355));
                let _ = tx.send(42);
            });
            let staller = tokio::spawn(async {
                tokio::time::sleep(Duration::from_millis(5)).await;
                std::thread::sleep(Duration::from_millis(300)); // the whole runtime stalls
            });
            let limit = Duration::from_millis(100);
            let ok = if awake {
                within_awake(limit, rx).await.is_ok()
            } else {
                tokio::time::timeout(limit, rx).await.is_ok()
            };
            staller.await.unwrap();
            answer.join().unwrap();
            ok
        }
        assert!(answer_after_a_stall(true).await);
        assert!(!answer_after_a_stall(false).await);
    }
}
