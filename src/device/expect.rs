//! An expectation mock of a [`Turntable`] (in the manner of embedded-hal-mock): a queue of the
//! calls the code under test must make, in order, each with the answer to give. A call that
//! is not the next expected one panics with both; [`ExpectTurntable::done`] checks that every
//! expectation was met, and dropping a mock whose `done()` was never called panics, so a test
//! cannot forget to check.
//!
//! Clones share one queue: keep a clone in the test, hand the other to the code under test.
//!
//! ```
//! use northbench::device::expect::{ExpectTurntable, Expect};
//! use northbench::device::{Direction, ErrorKind, Turntable};
//! # tokio::runtime::Builder::new_current_thread().build().unwrap().block_on(async {
//! let mut tt = ExpectTurntable::new([
//!     Expect::command_rate(10.0, Direction::Cw).with_error(ErrorKind::Timeout),
//!     Expect::stop(),
//! ]);
//! assert!(tt.command_rate(10.0, Direction::Cw).await.is_err());
//! tt.stop().await.unwrap();
//! tt.done();
//! # });
//! ```

use super::{
    BoxError, Direction, ErrorKind, GenericError, Identity, Turntable, TurntableLimits,
    TurntableStatus,
};
use async_trait::async_trait;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard};

/// A call on the turntable, as expected or as made.
#[derive(Debug, Clone, PartialEq)]
pub enum Call {
    Connect,
    Identify,
    CommandRate { rate_dps: f64, direction: Direction },
    Stop,
    SetAcceleration { accel_dps2: f64 },
    Status,
    ReadCapture { first_seq: u64, count: usize },
}

/// What an expected call answers.
#[derive(Debug, Clone, PartialEq)]
enum Answer {
    Done,
    Identity(Identity),
    Status(TurntableStatus),
    Capture(Vec<f64>),
    Error(ErrorKind),
}

/// One expected call and its answer.
#[derive(Debug, Clone, PartialEq)]
pub struct Expect {
    call: Call,
    answer: Answer,
}

impl Expect {
    /// `connect()`, answered Ok.
    pub fn connect() -> Self {
        Self::done_with(Call::Connect)
    }

    /// `identify()`, answered with `identity`.
    pub fn identify(identity: Identity) -> Self {
        Expect {
            call: Call::Identify,
            answer: Answer::Identity(identity),
        }
    }

    /// `command_rate(rate_dps, direction)`, answered Ok.
    pub fn command_rate(rate_dps: f64, direction: Direction) -> Self {
        Self::done_with(Call::CommandRate {
            rate_dps,
            direction,
        })
    }

    /// `stop()`, answered Ok.
    pub fn stop() -> Self {
        Self::done_with(Call::Stop)
    }

    /// `set_acceleration(accel_dps2)`, answered Ok.
    pub fn set_acceleration(accel_dps2: f64) -> Self {
        Self::done_with(Call::SetAcceleration { accel_dps2 })
    }

    /// `status()`, answered with `status`.
    pub fn status(status: TurntableStatus) -> Self {
        Expect {
            call: Call::Status,
            answer: Answer::Status(status),
        }
    }

    /// `read_capture(first_seq, count)`, answered with `angles_deg`.
    pub fn read_capture(first_seq: u64, count: usize, angles_deg: Vec<f64>) -> Self {
        Expect {
            call: Call::ReadCapture { first_seq, count },
            answer: Answer::Capture(angles_deg),
        }
    }

    /// The same call, answered with an error of `kind` instead.
    pub fn with_error(mut self, kind: ErrorKind) -> Self {
        self.answer = Answer::Error(kind);
        self
    }

    fn done_with(call: Call) -> Self {
        Expect {
            call,
            answer: Answer::Done,
        }
    }
}

#[derive(Debug)]
struct State {
    queue: VecDeque<Expect>,
    made: Vec<Call>,
    done: bool,
}

/// The mock; see the [module docs](self).
#[derive(Debug, Clone)]
pub struct ExpectTurntable {
    state: Arc<Mutex<State>>,
    limits: TurntableLimits,
}

impl ExpectTurntable {
    /// A mock expecting `expectations` in order, with limits of 100 °/s and 100 °/s².
    pub fn new(expectations: impl IntoIterator<Item = Expect>) -> Self {
        ExpectTurntable {
            state: Arc::new(Mutex::new(State {
                queue: expectations.into_iter().collect(),
                made: Vec::new(),
                done: false,
            })),
            limits: TurntableLimits {
                max_rate_dps: 100.0,
                max_accel_dps2: 100.0,
            },
        }
    }

    /// The same mock with other limits (what [`Turntable::limits`] returns).
    pub fn with_limits(mut self, limits: TurntableLimits) -> Self {
        self.limits = limits;
        self
    }

    /// Check that every expected call was made; panics naming those left. Call it once at
    /// the end of the test, on any clone.
    pub fn done(&mut self) {
        let mut s = self.lock();
        s.done = true;
        if !s.queue.is_empty() {
            let left: Vec<&Call> = s.queue.iter().map(|e| &e.call).collect();
            panic!(
                "ExpectTurntable: expected calls never made: {left:?} (calls made: {:?})",
                s.made
            );
        }
    }

    /// The calls made so far, in order.
    pub fn calls(&self) -> Vec<Call> {
        self.lock().made.clone()
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Take the next expectation, which must be `call`.
    fn next(&self, call: Call) -> Answer {
        let mut s = self.lock();
        s.made.push(call.clone());
        match s.queue.pop_front() {
            Some(e) if e.call == call => e.answer,
            Some(e) => {
                let made = s.made.clone();
                drop(s);
                panic!(
                    "ExpectTurntable: expected {:?}, got {call:?} (calls made: {made:?})",
                    e.call
                )
            }
            None => {
                let made = s.made.clone();
                drop(s);
                panic!(
                    "ExpectTurntable: no more calls expected, got {call:?} (calls made: {made:?})"
                )
            }
        }
    }

    fn answer(&self, call: Call) -> Result<Answer, BoxError> {
        match self.next(call) {
            Answer::Error(kind) => {
                Err(GenericError::new(kind, "expectation mock: scripted error").into())
            }
            a => Ok(a),
        }
    }
}

/// Panics if the last clone goes without `done()` having been called (unless the thread is
/// already panicking: the first failure is the one to read).
impl Drop for ExpectTurntable {
    fn drop(&mut self) {
        if Arc::strong_count(&self.state) == 1 && !std::thread::panicking() && !self.lock().done {
            panic!("ExpectTurntable dropped without done() being called");
        }
    }
}

#[async_trait]
impl Turntable for ExpectTurntable {
    async fn connect(&mut self) -> Result<(), BoxError> {
        self.answer(Call::Connect).map(|_| ())
    }

    async fn identify(&mut self) -> Result<Identity, BoxError> {
        match self.answer(Call::Identify)? {
            Answer::Identity(i) => Ok(i),
            _ => Ok(Identity::default()),
        }
    }

    async fn command_rate(&mut self, rate_dps: f64, direction: Direction) -> Result<(), BoxError> {
        self.limits.check_rate(rate_dps)?;
        self.answer(Call::CommandRate {
            rate_dps,
            direction,
        })
        .map(|_| ())
    }

    async fn stop(&mut self) -> Result<(), BoxError> {
        self.answer(Call::Stop).map(|_| ())
    }

    async fn set_acceleration(&mut self, accel_dps2: f64) -> Result<(), BoxError> {
        self.limits.check_accel(accel_dps2)?;
        self.answer(Call::SetAcceleration { accel_dps2 })
            .map(|_| ())
    }

    async fn status(&mut self) -> Result<TurntableStatus, BoxError> {
        match self.answer(Call::Status)? {
            Answer::Status(s) => Ok(s),
            _ => Ok(TurntableStatus::default()),
        }
    }

    async fn read_capture(&mut self, first_seq: u64, count: usize) -> Result<Vec<f64>, BoxError> {
        match self.answer(Call::ReadCapture { first_seq, count })? {
            Answer::Capture(a) => Ok(a),
            _ => Ok(Vec::new()),
        }
    }

    fn limits(&self) -> TurntableLimits {
        self.limits
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn block_on<F: std::future::Future>(f: F) -> F::Output {
        tokio::runtime::Builder::new_current_thread()
            .build()
            .expect("runtime")
            .block_on(f)
    }

    #[test]
    fn answers_in_order_and_done_passes() {
        let mut tt = ExpectTurntable::new([
            Expect::connect(),
            Expect::status(TurntableStatus {
                rate_dps: 10.0,
                ..TurntableStatus::default()
            }),
            Expect::stop().with_error(ErrorKind::Disconnected),
        ]);
        let mut handle = tt.clone();
        block_on(async {
            tt.connect().await.unwrap();
            assert_eq!(tt.status().await.unwrap().rate_dps, 10.0);
            let e = tt.stop().await.unwrap_err();
            assert_eq!(e.kind(), ErrorKind::Disconnected);
        });
        assert_eq!(
            handle.calls(),
            vec![Call::Connect, Call::Status, Call::Stop]
        );
        handle.done();
    }

    #[test]
    #[should_panic(expected = "expected Stop, got Connect")]
    fn an_unexpected_call_panics() {
        let mut tt = ExpectTurntable::new([Expect::stop()]);
        let _ = block_on(tt.connect());
    }

    #[test]
    #[should_panic(expected = "expected calls never made: [Stop]")]
    fn done_with_calls_left_panics() {
        let mut tt = ExpectTurntable::new([Expect::stop()]);
        tt.done();
    }

    #[test]
    #[should_panic(expected = "dropped without done()")]
    fn forgetting_done_panics() {
        let _tt = ExpectTurntable::new([]);
    }

    #[test]
    fn limits_are_checked_before_the_queue() {
        let mut tt = ExpectTurntable::new([]);
        let e = block_on(tt.command_rate(1000.0, Direction::Cw)).unwrap_err();
        assert_eq!(e.kind(), ErrorKind::LimitExceeded);
        assert!(tt.calls().is_empty());
        tt.done();
    }
}
