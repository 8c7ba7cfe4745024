//! Peak heap of a fit does not grow with the number of steps: a counting allocator (this
//! test binary's global allocator) records the peak of live bytes over the first steps and
//! over many more; the engine allocates its buffers once, so the later peak may not exceed
//! the earlier one by more than a small slack (the per-step KD-trees are built and freed
//! every step, so they are in both peaks).
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use meshflow_mesh::progress::Progress;
use meshflow_nmf::fit::{fit_with_observer, FitBackend, FitOptions};
use meshflow_nmf::{ReconstructOptions, Template};

struct Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            let live = LIVE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
            PEAK.fetch_max(live, Ordering::Relaxed);
        }
        p
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

#[test]
fn peak_memory_of_a_fit_is_flat_in_the_number_of_steps() {
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let model = meshflow_nmf::network::checkpoint::load(&root.join("models/nmf-small.safetensors")).unwrap();
    let cloud = meshflow_mesh::io::read_points(&root.join("blend-scenes/samples/vase.ply")).unwrap();
    let options = FitOptions {
        reconstruct: ReconstructOptions {
            template: Template::icosphere(3).unwrap(),
            max_certification_rounds: 1,
            ..ReconstructOptions::default()
        },
        max_iterations: 60,
        time_budget: 3600.0,
        backend: FitBackend::Engine,
        ..FitOptions::default()
    };
    let mut early_peak = 0usize;
    let mut late_peak = 0usize;
    fit_with_observer(&model, &cloud, &options, &Progress::new(), &mut |it| {
        let peak = PEAK.swap(LIVE.load(Ordering::Relaxed), Ordering::Relaxed);
        // Step 1 also holds the first certified solve's leftovers; measure from step 2.
        match it.iteration {
            1 => {}
            2..=10 => early_peak = early_peak.max(peak),
            _ => late_peak = late_peak.max(peak),
        }
    })
    .unwrap();
    assert!(early_peak > 0 && late_peak > 0);
    let slack = 256 * 1024;
    assert!(
        late_peak <= early_peak + slack,
        "peak heap grew from {early_peak} B (steps 2-10) to {late_peak} B (steps 11-60)"
    );
    eprintln!("peak heap: {early_peak} B over steps 2-10, {late_peak} B over steps 11-60");
}
