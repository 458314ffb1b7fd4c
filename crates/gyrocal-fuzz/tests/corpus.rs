//! Every input the fuzzers kept (`fuzz/corpus/TARGET`) and every crash they found
//! (`fuzz/regressions/TARGET`) runs through its harness again: a crash once fixed stays fixed,
//! and the corpus's coverage is exercised by the normal test command.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

/// Largest single allocation accepted while replaying an input: the fuzzers run with a 1 GiB
/// allocation limit, and nothing the harnesses do legitimately needs more than the decoders'
/// 64 MiB; a corrupt length that makes a parser reserve gigabytes fails here as it did there.
const MAX_ALLOCATION: usize = 256 << 20;

thread_local! {
    // Const-initialised and without destructor, so the allocator may touch it.
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

/// The system allocator, recording each thread's largest allocation.
struct Largest;

// SAFETY: forwards to the system allocator unchanged.
unsafe impl GlobalAlloc for Largest {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: the caller's contract is forwarded.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: as above.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

fn note(size: usize) {
    let _ = LARGEST.try_with(|l| l.set(l.get().max(size)));
}

#[global_allocator]
static ALLOCATOR: Largest = Largest;

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz")
}

fn inputs(kind: &str, target: &str) -> Vec<PathBuf> {
    let dir = fuzz_dir().join(kind).join(target);
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Vec::new();
    };
    let mut files: Vec<PathBuf> = entries
        .map(|e| e.expect("directory entry").path())
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    files
}

/// Runs `harness` on every kept input of `target`; fails naming each input that panics.
fn replay(target: &str, harness: fn(&[u8]), min_corpus: usize) {
    let corpus = inputs("corpus", target);
    assert!(
        corpus.len() >= min_corpus,
        "fuzz/corpus/{target} holds {} inputs, expected at least {min_corpus}",
        corpus.len()
    );
    let regressions = inputs("regressions", target);
    let mut failed = Vec::new();
    for path in corpus.iter().chain(&regressions) {
        let data = std::fs::read(path).expect("read input");
        LARGEST.with(|l| l.set(0));
        if catch_unwind(AssertUnwindSafe(|| harness(&data))).is_err() {
            failed.push(format!("{}: panics", path.display()));
        }
        let largest = LARGEST.with(Cell::get);
        if largest > MAX_ALLOCATION {
            failed.push(format!(
                "{}: allocates {largest} bytes at once",
                path.display()
            ));
        }
    }
    assert!(
        failed.is_empty(),
        "{} of {} inputs of {target} fail (rerun one with `cargo +nightly fuzz run {target} FILE` in fuzz/):\n{}",
        failed.len(),
        corpus.len() + regressions.len(),
        failed.join("\n")
    );
}

#[test]
fn recording_corpus_and_crashes() {
    replay("recording", gyrocal_fuzz::recording, 20);
}

#[test]
fn text_input_corpus_and_crashes() {
    replay("text_inputs", gyrocal_fuzz::text_inputs, 6);
}

#[test]
fn estimator_corpus_and_crashes() {
    replay("estimators", gyrocal_fuzz::estimators, 5);
}
