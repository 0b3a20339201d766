//! The allocator setting training runs under.
//!
//! candle allocates a fresh buffer for the result of every tensor operation and frees it soon
//! after. At the PPO update's sizes (minibatches of 384 rows × 256–512 f32 columns: 0.4–0.8 MB,
//! and gradients and Adam moments of the layers' sizes) glibc's default serves many such blocks
//! with a fresh `mmap` and unmaps them, or trims the heap they were on, when they are freed, so
//! operation after operation pays page faults and the zeroing of new pages (measured by `perf`
//! during `fame bench train`: page faults, page clearing and `memset` about 7 % of the run).
//! Kept on the heap and the heap left untrimmed, the same update takes 0.80–0.83 s instead of
//! 1.32–1.46 s per iteration in the same runs (`fame bench train` prints both, side by side).

/// Largest block served from the heap rather than its own mapping: ten times the largest tensor
/// of the paper's networks at the update's batch sizes (1,536 × 512 f32, 3 MB); the rare larger
/// block still gets a mapping of its own.
const HEAP_UP_TO_BYTES: i32 = 32 << 20;
/// Free memory at the top of the heap kept for reuse rather than returned to the system.
const KEEP_FREED_BYTES: i32 = 256 << 20;

/// Serves allocations up to 32 MiB from the heap and keeps up to 256 MiB freed at its top
/// instead of mapping and unmapping blocks one operation at a time. Returns whether the C
/// library took both settings (false off glibc, where nothing changes).
pub fn keep_tensor_buffers_on_the_heap() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: `mallopt` only changes glibc's thresholds for later allocations; it takes
        // glibc's own lock and is safe to call at any time.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, HEAP_UP_TO_BYTES) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, KEEP_FREED_BYTES) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The number of blocks glibc currently serves from mappings of their own.
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn mapped_blocks() -> usize {
        // SAFETY: mallinfo2 only reads glibc's counters.
        unsafe { libc::mallinfo2() }.hblks
    }

    /// Allocates and touches a block of `bytes`, returning how many more blocks are mapped
    /// while it lives.
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn mapped_by_a_block_of(bytes: usize) -> usize {
        let before = mapped_blocks();
        let block = std::hint::black_box(vec![1u8; bytes]);
        let during = mapped_blocks();
        drop(block);
        during.saturating_sub(before)
    }

    /// With a threshold below its size a 16 MB block gets a mapping of its own; with the
    /// training's settings the same block comes from the heap. (glibc only maps a block when
    /// its free lists and heap top cannot serve it, so the mapped case goes first, with a block
    /// larger than any freed before.)
    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn tensor_sized_blocks_come_from_the_heap() {
        // SAFETY: as in keep_tensor_buffers_on_the_heap.
        assert_eq!(unsafe { libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 20) }, 1);
        // (At least one: a test beside this one may map a block of its own meanwhile.)
        assert!(mapped_by_a_block_of(16 << 20) >= 1);
        assert!(keep_tensor_buffers_on_the_heap());
        assert_eq!(mapped_by_a_block_of(16 << 20), 0);
    }
}
