//! The widest vector instructions the processor has, chosen at run time,
//! for the few kernels that hold the largest share of a batch solve's time.
//!
//! The grid sums, the likelihood-region scan, the grid fit's screen and the
//! per-leg swarm's cost work on blocks of points side by side (four or
//! sixteen lanes of `f64`). Built
//! for the x86-64 baseline, the compiler packs them two lanes at a time
//! (SSE2); on a processor with AVX2 (x86-64-v3: Intel since 2013, AMD since
//! 2015) the same code packs four. [`widest_lanes`] runs a [`Kernel`]
//! compiled for AVX2 where the processor has it and as built everywhere
//! else, through `pulp`'s safe dispatch (this crate has no `unsafe`).
//!
//! Every result keeps its bits: a kernel is the same Rust operations in the
//! same order on either path, each lane's arithmetic is IEEE 754 (square
//! roots and divisions are correctly rounded at every width), Rust never
//! fuses a multiplication and an addition on its own, and no sum is
//! reordered. The kernels' tests compare both paths bit for bit.

/// A computation to run on the widest lanes.
///
/// `run` must be `#[inline(always)]`, and so must everything it calls that
/// should use the wider lanes: only what is inlined into the dispatched
/// function is compiled for AVX2 (a closure would not be: the compiler
/// calls it, compiled for the baseline).
pub trait Kernel {
    type Output;
    fn run(self) -> Self::Output;
}

struct Dispatched<K>(K);

impl<K: Kernel> pulp::WithSimd for Dispatched<K> {
    type Output = K::Output;

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) -> Self::Output {
        self.0.run()
    }
}

/// `kernel.run()`, compiled for AVX2 where this processor has it.
#[inline(always)]
pub fn widest_lanes<K: Kernel>(kernel: K) -> K::Output {
    pulp::Arch::new().dispatch(Dispatched(kernel))
}

/// `kernel.run()` as built for the baseline, never dispatched: the other
/// side of the kernels' bit-for-bit tests.
#[cfg(test)]
#[inline(always)]
pub fn baseline_lanes<K: Kernel>(kernel: K) -> K::Output {
    kernel.run()
}

/// Whether this processor takes [`widest_lanes`]'s AVX2 path (a test that
/// compares the two paths says so when it compares the baseline with itself).
#[cfg(test)]
pub fn has_wider_lanes() -> bool {
    !matches!(pulp::Arch::new(), pulp::Arch::Scalar)
}
