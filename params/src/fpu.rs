//! Flush-to-zero for subnormal floats.
//!
//! A noise-free closed loop converges geometrically, so errors and
//! residuals decay until their squares (in norms) and then the values
//! themselves fall below 2.2e-308, where x86 and ARM cores take a slow
//! microcode path for each operation: a real-time hazard and a 2x slowdown
//! of long runs. Every ftc-mas binary therefore sets flush-to-zero (and,
//! on x86, denormals-are-zero) in each thread that runs a core; results
//! differ from IEEE gradual underflow only below 2.2e-308.

/// Sets flush-to-zero (and denormals-are-zero) for the calling thread.
/// Returns whether the platform supports it.
pub fn flush_subnormals_to_zero() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        let mut csr: u32 = 0;
        // SAFETY: stmxcsr/ldmxcsr read and write the SSE control register of
        // this thread only; bits 15 (FTZ) and 6 (DAZ) change no other state.
        unsafe {
            std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack));
            csr |= (1 << 15) | (1 << 6);
            std::arch::asm!("ldmxcsr [{}]", in(reg) &csr, options(nostack));
        }
        true
    }
    #[cfg(target_arch = "aarch64")]
    {
        let mut fpcr: u64;
        // SAFETY: FPCR is this thread's floating-point control register;
        // bit 24 (FZ) only selects flush-to-zero.
        unsafe {
            std::arch::asm!("mrs {}, fpcr", out(reg) fpcr, options(nomem, nostack));
            fpcr |= 1 << 24;
            std::arch::asm!("msr fpcr, {}", in(reg) fpcr, options(nomem, nostack));
        }
        true
    }
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn subnormals_flush() {
        let t = std::thread::spawn(|| {
            assert!(super::flush_subnormals_to_zero());
            let tiny = std::hint::black_box(1e-200f64);
            tiny * tiny
        });
        assert_eq!(t.join().unwrap(), 0.0);
        // Other threads keep gradual underflow.
        let tiny = std::hint::black_box(1e-160f64);
        assert!(tiny * tiny > 0.0);
    }
}
