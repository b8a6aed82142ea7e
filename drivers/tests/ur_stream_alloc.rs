//! The servo streaming loop does not allocate: a counting global allocator counts allocations
//! made on the streaming thread while `ServoStreamer::run` runs (1 s at 500 Hz against the
//! fake cell).

mod ur_support;

use drivers::ur::control::{ControlConfig, ServoParams, UrControl};
use drivers::ur::stream::{JointTrajectory, ServoStreamer, StreamOptions};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::Duration;

struct Counting;

thread_local! {
    static TRACK: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

fn note() {
    let _ = TRACK.try_with(|t| {
        if t.get() {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        }
    });
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static A: Counting = Counting;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn streaming_loop_does_not_allocate() {
    let cell = ur_support::fake_cell("127.0.0.61", Default::default()).await;
    let mut c = ControlConfig::new("unused");
    c.rtde.addr = cell.rtde.addr.clone();
    c.script_addr = cell.script_addr.clone();
    // this test is about allocation, not timing: tolerate a loaded machine's stalls
    c.watchdog_timeout = Duration::from_secs(1);
    let ctl = UrControl::connect(c).await.unwrap();
    ctl.start_program().await.unwrap();
    let q0 = ctl.status().actual_q;
    let traj = JointTrajectory::new(
        0.002,
        (0..500)
            .map(|i| {
                let mut q = q0;
                q[0] += 1e-4 * i as f64;
                q
            })
            .collect(),
    )
    .unwrap();
    let mut servo = ctl.servo(ServoParams::default()).await.unwrap();
    let handle = tokio::runtime::Handle::current();
    let (tx, rx) = tokio::sync::oneshot::channel();
    std::thread::spawn(move || {
        let mut s = ServoStreamer::new(traj.duration(), StreamOptions::default());
        // warm the thread's runtime context once (thread-local setup allocates on first use)
        let _ = servo.set_blocking(&handle, &q0);
        // the counter works: one allocation is seen
        TRACK.with(|t| t.set(true));
        drop(std::hint::black_box(Vec::<u8>::with_capacity(16)));
        TRACK.with(|t| t.set(false));
        assert_eq!(COUNT.with(|c| c.replace(0)), 1);
        TRACK.with(|t| t.set(true));
        let r = s.run(&handle, &mut servo, &traj);
        TRACK.with(|t| t.set(false));
        let n = COUNT.with(|c| c.get());
        let _ = tx.send((r.map_err(|e| e.to_string()), n, s.report(), servo));
    });
    let (ok, allocations, rep, servo) = tokio::time::timeout(Duration::from_secs(10), rx)
        .await
        .unwrap()
        .unwrap();
    servo.stop(2.0).await.unwrap();
    assert!(ok.is_ok(), "{ok:?} {rep:?}");
    assert!(rep.cycles > 400);
    assert_eq!(
        allocations, 0,
        "the streaming loop allocated {allocations} times"
    );
}
