//! Large grid arrays on transparent huge pages.
//!
//! Training gathers and scatters at random over arrays of hundreds of MB (an 8M-point grid
//! holds 400 MB of coefficients, as much again per gradient buffer and twice that in Adam
//! moments). With 4 KiB pages nearly every access misses the TLB, and in a virtual machine a
//! TLB miss walks two page tables. Linux backs memory with 2 MiB pages when asked to
//! (`madvise(MADV_HUGEPAGE)`, honoured in the common `madvise` THP mode), which covers such
//! arrays with a few hundred TLB entries. Elsewhere, or when the kernel refuses, nothing
//! changes but speed.

/// Huge pages are 2 MiB on x86-64 and on most aarch64 kernels.
const HUGE_PAGE: usize = 2 << 20;

/// Asks the kernel to back the 2 MiB-aligned interior of `s` with huge pages. Best on memory
/// not touched yet (a fresh `vec![0; n]`): later page faults then allocate huge pages directly.
pub fn advise_huge_pages<T>(s: &mut [T]) {
    let start = s.as_mut_ptr() as usize;
    let end = start + std::mem::size_of_val(s);
    let lo = start.next_multiple_of(HUGE_PAGE);
    let hi = end / HUGE_PAGE * HUGE_PAGE;
    if hi > lo {
        advise(lo, hi - lo);
    }
}

#[cfg(target_os = "linux")]
fn advise(addr: usize, len: usize) {
    // SAFETY: `[addr, addr + len)` lies inside a live allocation the caller holds mutably, and
    // MADV_HUGEPAGE changes only how the kernel backs those pages, never their contents. A
    // failure (THP disabled, old kernel) leaves the mapping as it was; the result is ignored.
    unsafe {
        libc::madvise(addr as *mut libc::c_void, len, libc::MADV_HUGEPAGE);
    }
}

#[cfg(not(target_os = "linux"))]
fn advise(_addr: usize, _len: usize) {}

/// A zeroed `Vec` advised for huge pages (see the module header).
pub fn zeroed(n: usize) -> Vec<f32> {
    let mut v = vec![0.0f32; n];
    advise_huge_pages(&mut v);
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn advised_memory_keeps_its_contents() {
        // Large enough to contain an aligned 2 MiB extent, small and large sizes alike.
        for n in [0, 1, 1000, (3 * HUGE_PAGE) / 4 + 17] {
            let mut v = zeroed(n);
            assert_eq!(v.len(), n);
            assert!(v.iter().all(|&x| x == 0.0));
            for (i, x) in v.iter_mut().enumerate() {
                *x = i as f32;
            }
            advise_huge_pages(&mut v);
            assert!(v.iter().enumerate().all(|(i, &x)| x == i as f32));
        }
    }
}
