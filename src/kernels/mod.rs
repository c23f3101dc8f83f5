//! The project's own SIMD kernels, and the one module where `unsafe` is allowed for them.
//!
//! Every kernel has a scalar reference beside it (the tests compare the two on random shapes,
//! including the partial blocks at the edges), a safe entry point that checks every length and
//! offset before any vector code runs, and a run-time choice of instruction set: the same binary
//! runs on any x86-64 (and on other architectures, with the scalar path).
//!
//! `TELLO_YAW_KERNELS=auto|avx512|avx2|scalar` forces a path (read once per process); a request above
//! what the CPU has falls back to the best path it does have, never to an instruction it lacks.
//! AVX-512 (`Isa::Avx512`): only [`pconv`] has a kernel for it (tested on an AVX-512 EPYC);
//! the flat-row kernel of [`conv`] runs its AVX2 path there.
#![allow(unsafe_code)]

pub mod conv;
pub mod pconv;

use std::sync::OnceLock;

/// An instruction-set path of the kernels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Isa {
    /// Plain Rust, no intrinsics: the reference, and the fallback everywhere.
    Scalar,
    /// x86-64 AVX2 + FMA.
    Avx2,
    /// x86-64 AVX-512F (with AVX2 + FMA): only the point convolution ([`pconv`]) has a
    /// kernel for it; the others run their AVX2 kernel.
    Avx512,
}

impl Isa {
    /// The best path this CPU supports.
    pub fn detected() -> Isa {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Isa::Avx512;
            }
            return Isa::Avx2;
        }
        Isa::Scalar
    }

    /// The path asked for by `TELLO_YAW_KERNELS` (`auto` or unset: the best), capped at what the
    /// CPU has. An unknown value is reported once on stderr and treated as `auto`.
    pub fn from_env_value(value: Option<&str>) -> Isa {
        let best = Isa::detected();
        match value.map(str::trim) {
            None | Some("") | Some("auto") => best,
            Some("scalar") => Isa::Scalar,
            Some("avx2") => best.min(Isa::Avx2),
            Some("avx512") => best.min(Isa::Avx512),
            Some(other) => {
                eprintln!(
                    "warning: TELLO_YAW_KERNELS={other:?} is not one of auto, avx512, avx2, scalar; using auto"
                );
                best
            }
        }
    }

    /// The process-wide choice (environment read on first use).
    pub fn selected() -> Isa {
        static SELECTED: OnceLock<Isa> = OnceLock::new();
        *SELECTED
            .get_or_init(|| Isa::from_env_value(std::env::var("TELLO_YAW_KERNELS").ok().as_deref()))
    }

    /// Lower-case name, as in the environment variable.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Scalar => "scalar",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn forcing_never_goes_above_the_cpu() {
        let best = Isa::detected();
        assert_eq!(Isa::from_env_value(None), best);
        assert_eq!(Isa::from_env_value(Some("auto")), best);
        assert_eq!(Isa::from_env_value(Some("scalar")), Isa::Scalar);
        assert!(Isa::from_env_value(Some("avx2")) <= best);
        assert!(Isa::from_env_value(Some("avx2")) <= Isa::Avx2);
        assert!(Isa::from_env_value(Some("avx512")) <= best);
        assert_eq!(Isa::from_env_value(Some("bogus")), best);
    }
}
