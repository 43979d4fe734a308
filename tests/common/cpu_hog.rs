//! A CPU hog per core, shared by every test of a binary that asks for one: a bench host is
//! busy too, but tests running side by side must not stack hogs (two loaded tests would put
//! four hogs on two cores, more than any bench host).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

struct Running {
    users: usize,
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

static HOG: Mutex<Option<Running>> = Mutex::new(None);

/// Keeps every core busy (one busy-looping thread each) while any `CpuHog` lives.
pub struct CpuHog(());

impl CpuHog {
    pub fn start() -> Self {
        let mut hog = HOG.lock().unwrap_or_else(|p| p.into_inner());
        match hog.as_mut() {
            Some(r) => r.users += 1,
            None => {
                let stop = Arc::new(AtomicBool::new(false));
                let n = std::thread::available_parallelism().map_or(2, |n| n.get());
                let threads = (0..n)
                    .map(|_| {
                        let stop = stop.clone();
                        std::thread::spawn(move || {
                            let mut x = 0u64;
                            while !stop.load(Ordering::Relaxed) {
                                x = std::hint::black_box(
                                    x.wrapping_mul(6364136223846793005).wrapping_add(1),
                                );
                            }
                        })
                    })
                    .collect();
                *hog = Some(Running {
                    users: 1,
                    stop,
                    threads,
                });
            }
        }
        CpuHog(())
    }
}

impl Drop for CpuHog {
    fn drop(&mut self) {
        let mut hog = HOG.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(r) = hog.as_mut() {
            r.users -= 1;
            if r.users == 0 {
                let r = hog.take().expect("checked above");
                r.stop.store(true, Ordering::Relaxed);
                for t in r.threads {
                    let _ = t.join();
                }
            }
        }
    }
}
