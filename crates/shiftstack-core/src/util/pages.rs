//! Buffers of planes: sized in place, and backed by 2 MB pages where Linux allows.

/// Sets `v` to `len` zeros, reusing its allocation (see `sized`).
pub(crate) fn zeroed(v: &mut Vec<f32>, len: usize) {
    v.clear();
    sized(v, len);
}

/// Sets `v` to `len` values, reusing its allocation and keeping what it held (zeros where
/// it grows), for buffers whose every value read is written first. A new allocation is
/// backed by 2 MB pages where the system allows: the kernels touch rows of many planes at
/// once, each in its own 4 KB page otherwise (mode shift's chunk of centres reads some
/// 1,100: 7 rows x K frames x 10 planes), far more than the TLB holds, and each fresh
/// 4 KB page is a fault.
pub(crate) fn sized(v: &mut Vec<f32>, len: usize) {
    if v.capacity() < len {
        *v = Vec::with_capacity(len);
        advise_huge_pages(v);
    }
    v.resize(len, 0.0);
}

/// Asks Linux to back the (not yet touched) capacity of `v` with transparent huge pages.
fn advise_huge_pages(v: &mut Vec<f32>) {
    #[cfg(target_os = "linux")]
    {
        const HUGE: usize = 2 << 20;
        let start = v.as_mut_ptr() as usize;
        let end = start + v.capacity() * std::mem::size_of::<f32>();
        let (first, last) = (start.div_ceil(HUGE) * HUGE, end / HUGE * HUGE);
        if last > first {
            // SAFETY: the range lies inside `v`'s allocation, and MADV_HUGEPAGE only
            // changes how it is backed, not its contents. A refusal is harmless.
            unsafe {
                libc::madvise(first as *mut libc::c_void, last - first, libc::MADV_HUGEPAGE);
            }
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = v;
}
