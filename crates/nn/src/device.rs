//! Run-time device selection.
//!
//! A device is named by a string on the command line: `cpu` (burn's Flex backend, the default;
//! pure Rust, SIMD + rayon) or `cuda` / `cuda:N` (burn's CubeCL CUDA backend, kernels compiled
//! at run time through NVRTC). CUDA is only available when this crate is built with the `cuda`
//! feature; without it, asking for `cuda` is a typed [`DeviceError::CudaNotCompiled`] that says
//! how to rebuild, never a panic. Parsing needs no GPU.
//!
//! ```
//! use reset_nn::device::DeviceSpec;
//! let spec: DeviceSpec = "cpu".parse().unwrap();
//! let dev = spec.device().unwrap();          // inference device
//! let train_dev = spec.train_device().unwrap(); // the same with autodiff
//! # let _ = (dev, train_dev);
//! ```

use std::fmt;
use std::str::FromStr;

use burn::tensor::Device;

/// What went wrong choosing a device.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum DeviceError {
    /// The name is not `cpu`, `cuda` or `cuda:N`.
    #[error("unknown device {0:?}: expected `cpu`, `cuda` or `cuda:N` (N a GPU index)")]
    Unknown(String),
    /// `cuda:N` with an N that is not a non-negative integer.
    #[error("bad CUDA device index in {0:?}: expected `cuda:N` with N a non-negative integer")]
    BadIndex(String),
    /// A CUDA device was asked for, but this binary was built without CUDA support.
    #[error(
        "device {0:?} needs CUDA support, which this build lacks: rebuild with `--features cuda` \
         (e.g. `cargo build --release -p reset-il --features cuda`)"
    )]
    CudaNotCompiled(String),
}

/// A device named on the command line, parsed but not yet opened.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DeviceSpec {
    /// burn's Flex CPU backend.
    #[default]
    Cpu,
    /// CUDA GPU with this index.
    Cuda(usize),
}

impl FromStr for DeviceSpec {
    type Err = DeviceError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim().to_ascii_lowercase();
        match t.as_str() {
            "cpu" | "flex" => Ok(DeviceSpec::Cpu),
            "cuda" | "gpu" => Ok(DeviceSpec::Cuda(0)),
            _ => match t.strip_prefix("cuda:") {
                Some(i) => i
                    .parse::<usize>()
                    .map(DeviceSpec::Cuda)
                    .map_err(|_| DeviceError::BadIndex(s.to_string())),
                None => Err(DeviceError::Unknown(s.to_string())),
            },
        }
    }
}

impl fmt::Display for DeviceSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DeviceSpec::Cpu => write!(f, "cpu"),
            DeviceSpec::Cuda(i) => write!(f, "cuda:{i}"),
        }
    }
}

impl DeviceSpec {
    /// The burn device for inference (no autodiff).
    pub fn device(&self) -> Result<Device, DeviceError> {
        match *self {
            DeviceSpec::Cpu => Ok(Device::flex()),
            #[cfg(feature = "cuda")]
            DeviceSpec::Cuda(i) => Ok(Device::cuda(i)),
            #[cfg(not(feature = "cuda"))]
            DeviceSpec::Cuda(_) => Err(DeviceError::CudaNotCompiled(self.to_string())),
        }
    }

    /// The burn device for training: [`DeviceSpec::device`] with autodiff enabled.
    pub fn train_device(&self) -> Result<Device, DeviceError> {
        Ok(self.device()?.autodiff())
    }

    /// Whether this build can open CUDA devices at all.
    pub fn cuda_compiled() -> bool {
        cfg!(feature = "cuda")
    }
}

/// Parse a device name and open it for inference: `parse_device("cpu")`.
pub fn parse_device(name: &str) -> Result<Device, DeviceError> {
    name.parse::<DeviceSpec>()?.device()
}

/// Parse a device name and open it for training (autodiff on).
pub fn parse_train_device(name: &str) -> Result<Device, DeviceError> {
    name.parse::<DeviceSpec>()?.train_device()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_names() {
        assert_eq!("cpu".parse::<DeviceSpec>(), Ok(DeviceSpec::Cpu));
        assert_eq!(" CPU ".parse::<DeviceSpec>(), Ok(DeviceSpec::Cpu));
        assert_eq!("cuda".parse::<DeviceSpec>(), Ok(DeviceSpec::Cuda(0)));
        assert_eq!("cuda:3".parse::<DeviceSpec>(), Ok(DeviceSpec::Cuda(3)));
        assert!(matches!(
            "cuda:x".parse::<DeviceSpec>(),
            Err(DeviceError::BadIndex(_))
        ));
        assert!(matches!(
            "tpu".parse::<DeviceSpec>(),
            Err(DeviceError::Unknown(_))
        ));
        assert_eq!(DeviceSpec::Cuda(2).to_string(), "cuda:2");
    }

    #[test]
    fn cpu_device_opens_and_computes() {
        let dev = parse_device("cpu").unwrap();
        let t = burn::tensor::Tensor::<1>::from_floats([1.0, 2.0], &dev);
        let s: f32 = t.sum().into_scalar();
        assert_eq!(s, 3.0);
        assert!(parse_train_device("cpu").unwrap().is_autodiff());
    }

    #[cfg(not(feature = "cuda"))]
    #[test]
    fn cuda_without_feature_is_typed_error() {
        let e = parse_device("cuda:1").unwrap_err();
        assert_eq!(e, DeviceError::CudaNotCompiled("cuda:1".into()));
        assert!(e.to_string().contains("--features cuda"));
    }
}
