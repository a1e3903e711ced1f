//! A clean vector-register state after faer's large products.
//!
//! faer 0.24.4's products above its small-matrix kernels run the AVX-512 kernels of `gemm` 0.19,
//! which return with the upper halves of the vector registers still dirty: no `vzeroupper`
//! follows them. From then on, every switch between VEX-encoded code (glibc's `__expm1_fma`,
//! `__sincos_fma`, ...) and legacy SSE code (glibc's `tanh`, and this workspace's own scalar code,
//! built for baseline x86-64) costs a state transition, which makes a scalar `tanh` after a
//! large product many times slower. [`after_product`] puts the state back, as the compiler
//! does after its own vector code.

/// Clears the upper halves of the vector registers (`vzeroupper`) when the CPU has AVX; nothing
/// elsewhere.
#[inline]
pub(crate) fn after_product() {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        // SAFETY: `vzeroupper` reads no memory and writes only bits 128 and up of the vector
        // registers. `clobber_abi("C")` marks every caller-saved register (all vector registers
        // on x86-64) as clobbered, so the compiler keeps no value in them across this block, and
        // the instruction exists on every CPU with AVX, which is checked first.
        #[allow(unsafe_code)]
        unsafe {
            std::arch::asm!("vzeroupper", clobber_abi("C"), options(nomem, nostack));
        }
    }
}
