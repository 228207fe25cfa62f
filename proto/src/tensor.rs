//! Building and reading [`Tensor`]s.
//!
//! A [`Tensor`] carries `product(shape)` elements of its [`DType`], packed
//! little-endian in row-major order. The constructors here check that the
//! number of values matches the shape; the readers check the dtype and that
//! `data.len() == product(shape) * item_size`, and report what is wrong in a
//! [`TensorError`] whose `Display` is suitable for an `INVALID_ARGUMENT`
//! status message (prefix it with the field path, e.g. `actions: ...`).
//!
//! Booleans are carried as [`DType::DtypeUint8`] with values 0/1
//! ([`Tensor::from_bool`], [`Tensor::to_bool_vec`]).

use crate::v1::{DType, Tensor};

/// What is wrong with a tensor or with the data given to build one.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TensorError {
    /// The tensor's dtype is `DTYPE_UNSPECIFIED` or not a known value.
    #[error("invalid dtype {}", dtype_name(*.found))]
    InvalidDtype {
        /// Raw dtype value found.
        found: i32,
    },
    /// The tensor's dtype is not the one required.
    #[error("dtype is {}, expected {}", dtype_name(*.found), .expected.as_str_name())]
    DtypeMismatch {
        /// Required dtype.
        expected: DType,
        /// Raw dtype value found.
        found: i32,
    },
    /// `data` does not hold `product(shape) * item_size` bytes.
    #[error(
        "data has {actual_bytes} bytes, expected {expected_bytes} \
         (shape {shape:?} of {})",
        .dtype.as_str_name()
    )]
    DataLength {
        /// The tensor's shape.
        shape: Vec<u64>,
        /// The tensor's dtype.
        dtype: DType,
        /// `product(shape) * item_size(dtype)`.
        expected_bytes: usize,
        /// `data.len()`.
        actual_bytes: usize,
    },
    /// The number of elements (or bytes) of the shape does not fit in
    /// `usize`.
    #[error("shape {shape:?} is too large")]
    ShapeTooLarge {
        /// The offending shape.
        shape: Vec<u64>,
    },
    /// A constructor was given a number of values different from
    /// `product(shape)`.
    #[error("{actual} values given for shape {shape:?}, which holds {expected}")]
    ElementCount {
        /// The requested shape.
        shape: Vec<u64>,
        /// `product(shape)`.
        expected: usize,
        /// Number of values given.
        actual: usize,
    },
    /// The tensor's shape is not the one required.
    #[error("shape is {actual:?}, expected {expected:?}")]
    ShapeMismatch {
        /// Required shape.
        expected: Vec<u64>,
        /// The tensor's shape.
        actual: Vec<u64>,
    },
    /// A floating-point element is NaN or infinite.
    #[error("element {index:?} is {value}, must be finite")]
    NonFinite {
        /// Multi-dimensional index of the first offending element.
        index: Vec<u64>,
        /// Its value.
        value: f64,
    },
    /// An element of a boolean (uint8) tensor is neither 0 nor 1.
    #[error("element {index:?} is {value}, a boolean must be 0 or 1")]
    InvalidBool {
        /// Multi-dimensional index of the first offending element.
        index: Vec<u64>,
        /// Its value.
        value: u8,
    },
}

/// Name of a raw dtype value for messages.
fn dtype_name(raw: i32) -> String {
    match DType::try_from(raw) {
        Ok(dtype) => dtype.as_str_name().to_owned(),
        Err(_) => format!("unknown dtype value {raw}"),
    }
}

/// Number of elements of `shape` (1 for the empty shape), checked for
/// overflow.
///
/// # Errors
/// [`TensorError::ShapeTooLarge`] if the product does not fit in `usize`.
pub fn element_count(shape: &[u64]) -> Result<usize, TensorError> {
    shape
        .iter()
        .try_fold(1usize, |acc, &dim| {
            usize::try_from(dim).ok().and_then(|d| acc.checked_mul(d))
        })
        .ok_or_else(|| TensorError::ShapeTooLarge {
            shape: shape.to_vec(),
        })
}

/// Row-major multi-index of flat element `flat` in `shape`.
fn unravel(mut flat: usize, shape: &[u64]) -> Vec<u64> {
    let mut index = vec![0u64; shape.len()];
    for (slot, &dim) in index.iter_mut().zip(shape).rev() {
        if dim == 0 {
            continue;
        }
        // `flat < product(shape)`, so every quotient fits in u64.
        let flat64 = flat as u64;
        *slot = flat64 % dim;
        flat = (flat64 / dim) as usize;
    }
    index
}

mod sealed {
    pub trait Sealed {}
}

/// An element type that a [`Tensor`] can carry.
///
/// Implemented for `f32`, `f64`, `u8`, `i32`, `i64` and `u64` (sealed).
pub trait Element: Copy + sealed::Sealed {
    /// The dtype of tensors of this element type.
    const DTYPE: DType;
    /// Size of one element in bytes.
    const SIZE: usize;
    /// Writes the little-endian encoding of `self` into exactly [`Self::SIZE`] bytes.
    fn write_le(self, out: &mut [u8]);
    /// Decodes one element from exactly [`Self::SIZE`] little-endian bytes.
    fn read_le(bytes: &[u8]) -> Self;
}

macro_rules! impl_element {
    ($($ty:ty => $dtype:ident),* $(,)?) => {$(
        impl sealed::Sealed for $ty {}

        impl Element for $ty {
            const DTYPE: DType = DType::$dtype;
            const SIZE: usize = std::mem::size_of::<$ty>();

            #[inline]
            fn write_le(self, out: &mut [u8]) {
                out.copy_from_slice(&self.to_le_bytes());
            }

            #[inline]
            fn read_le(bytes: &[u8]) -> Self {
                let mut raw = [0u8; std::mem::size_of::<$ty>()];
                raw.copy_from_slice(bytes);
                <$ty>::from_le_bytes(raw)
            }
        }
    )*};
}

impl_element! {
    f32 => DtypeFloat32,
    f64 => DtypeFloat64,
    u8 => DtypeUint8,
    i32 => DtypeInt32,
    i64 => DtypeInt64,
    u64 => DtypeUint64,
}

impl DType {
    /// Size of one element in bytes; `None` for [`DType::DtypeUnspecified`].
    #[must_use]
    pub const fn item_size(self) -> Option<usize> {
        match self {
            DType::DtypeUnspecified => None,
            DType::DtypeUint8 => Some(1),
            DType::DtypeFloat32 | DType::DtypeInt32 => Some(4),
            DType::DtypeFloat64 | DType::DtypeInt64 | DType::DtypeUint64 => Some(8),
        }
    }
}

macro_rules! typed_accessors {
    ($($from:ident, $to:ident, $ty:ty, $name:literal;)*) => {$(
        #[doc = concat!("Builds a ", $name, " tensor of `shape` from row-major `values`.")]
        ///
        /// # Errors
        /// [`TensorError::ElementCount`] if `values.len() != product(shape)`,
        /// [`TensorError::ShapeTooLarge`] if the product overflows.
        pub fn $from(shape: impl Into<Vec<u64>>, values: &[$ty]) -> Result<Self, TensorError> {
            Self::from_slice(shape, values)
        }

        #[doc = concat!("Reads a ", $name, " tensor's elements in row-major order.")]
        ///
        /// # Errors
        /// [`TensorError::DtypeMismatch`], [`TensorError::DataLength`] or
        /// [`TensorError::ShapeTooLarge`] if the tensor is not a well-formed
        #[doc = concat!($name, " tensor.")]
        pub fn $to(&self) -> Result<Vec<$ty>, TensorError> {
            self.to_vec()
        }
    )*};
}

impl Tensor {
    /// Builds a tensor of `shape` from row-major `values`.
    ///
    /// # Errors
    /// [`TensorError::ElementCount`] if `values.len() != product(shape)`,
    /// [`TensorError::ShapeTooLarge`] if the product overflows.
    pub fn from_slice<T: Element>(
        shape: impl Into<Vec<u64>>,
        values: &[T],
    ) -> Result<Self, TensorError> {
        let shape = shape.into();
        let expected = element_count(&shape)?;
        if values.len() != expected {
            return Err(TensorError::ElementCount {
                shape,
                expected,
                actual: values.len(),
            });
        }
        // Sized once, then filled chunk by chunk: the loop has no capacity checks, so it
        // compiles to straight copies (faster than pushing element by element:
        // BENCHMARKS.md, "The service over loopback").
        let mut data = vec![0u8; values.len() * T::SIZE];
        for (chunk, &value) in data.chunks_exact_mut(T::SIZE).zip(values) {
            value.write_le(chunk);
        }
        Ok(Self {
            dtype: T::DTYPE as i32,
            shape,
            data,
        })
    }

    /// Reads the elements in row-major order as `T`.
    ///
    /// # Errors
    /// [`TensorError::DtypeMismatch`] if the dtype is not `T`'s,
    /// [`TensorError::DataLength`] if `data` has the wrong length,
    /// [`TensorError::ShapeTooLarge`] if the shape's size overflows.
    pub fn to_vec<T: Element>(&self) -> Result<Vec<T>, TensorError> {
        if self.dtype != T::DTYPE as i32 {
            return Err(TensorError::DtypeMismatch {
                expected: T::DTYPE,
                found: self.dtype,
            });
        }
        self.check_data_length(T::DTYPE)?;
        Ok(self.data.chunks_exact(T::SIZE).map(T::read_le).collect())
    }

    typed_accessors! {
        from_f32, to_f32_vec, f32, "float32";
        from_f64, to_f64_vec, f64, "float64";
        from_u8, to_u8_vec, u8, "uint8";
        from_i32, to_i32_vec, i32, "int32";
        from_i64, to_i64_vec, i64, "int64";
        from_u64, to_u64_vec, u64, "uint64";
    }

    /// Builds a boolean (uint8 0/1) tensor of `shape` from row-major
    /// `values`.
    ///
    /// # Errors
    /// As [`Tensor::from_slice`].
    pub fn from_bool(shape: impl Into<Vec<u64>>, values: &[bool]) -> Result<Self, TensorError> {
        let bytes: Vec<u8> = values.iter().map(|&b| u8::from(b)).collect();
        Self::from_slice(shape, &bytes)
    }

    /// Reads a boolean (uint8 0/1) tensor's elements in row-major order.
    ///
    /// # Errors
    /// As [`Tensor::to_vec`], plus [`TensorError::InvalidBool`] for an
    /// element other than 0 or 1.
    pub fn to_bool_vec(&self) -> Result<Vec<bool>, TensorError> {
        let bytes: Vec<u8> = self.to_vec()?;
        if let Some(flat) = bytes.iter().position(|&b| b > 1) {
            return Err(TensorError::InvalidBool {
                index: unravel(flat, &self.shape),
                value: bytes[flat],
            });
        }
        Ok(bytes.into_iter().map(|b| b == 1).collect())
    }

    /// Reads a float32 tensor and additionally requires every element to be
    /// finite (no NaN or infinity), as the server does for actions.
    ///
    /// # Errors
    /// As [`Tensor::to_f32_vec`], plus [`TensorError::NonFinite`] naming the
    /// first non-finite element.
    pub fn to_f32_vec_finite(&self) -> Result<Vec<f32>, TensorError> {
        let values = self.to_f32_vec()?;
        if let Some(flat) = values.iter().position(|v| !v.is_finite()) {
            return Err(TensorError::NonFinite {
                index: unravel(flat, &self.shape),
                value: f64::from(values[flat]),
            });
        }
        Ok(values)
    }

    /// Number of elements, `product(shape)` (1 for a scalar).
    ///
    /// # Errors
    /// [`TensorError::ShapeTooLarge`] if it does not fit in `usize`.
    pub fn num_elements(&self) -> Result<usize, TensorError> {
        element_count(&self.shape)
    }

    /// Checks that the tensor is well formed: a known, specified dtype and
    /// `data.len() == product(shape) * item_size`.
    ///
    /// # Errors
    /// [`TensorError::InvalidDtype`], [`TensorError::DataLength`] or
    /// [`TensorError::ShapeTooLarge`].
    pub fn validate(&self) -> Result<(), TensorError> {
        match DType::try_from(self.dtype) {
            Ok(dtype) if dtype != DType::DtypeUnspecified => self.check_data_length(dtype),
            _ => Err(TensorError::InvalidDtype { found: self.dtype }),
        }
    }

    /// Checks that the tensor's shape is exactly `expected`.
    ///
    /// # Errors
    /// [`TensorError::ShapeMismatch`] otherwise.
    pub fn check_shape(&self, expected: &[u64]) -> Result<(), TensorError> {
        if self.shape == expected {
            Ok(())
        } else {
            Err(TensorError::ShapeMismatch {
                expected: expected.to_vec(),
                actual: self.shape.clone(),
            })
        }
    }

    fn check_data_length(&self, dtype: DType) -> Result<(), TensorError> {
        let too_large = || TensorError::ShapeTooLarge {
            shape: self.shape.clone(),
        };
        let item_size = dtype.item_size().ok_or(TensorError::InvalidDtype {
            found: dtype as i32,
        })?;
        let expected_bytes = self
            .num_elements()?
            .checked_mul(item_size)
            .ok_or_else(too_large)?;
        if self.data.len() == expected_bytes {
            Ok(())
        } else {
            Err(TensorError::DataLength {
                shape: self.shape.clone(),
                dtype,
                expected_bytes,
                actual_bytes: self.data.len(),
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f32_round_trip_is_little_endian_row_major() -> Result<(), TensorError> {
        let t = Tensor::from_f32(vec![2, 2], &[1.0, 2.0, 3.0, -0.5])?;
        assert_eq!(t.dtype(), DType::DtypeFloat32);
        assert_eq!(t.shape, vec![2, 2]);
        assert_eq!(&t.data[..4], &1.0f32.to_le_bytes());
        assert_eq!(&t.data[12..], &(-0.5f32).to_le_bytes());
        assert_eq!(t.to_f32_vec()?, vec![1.0, 2.0, 3.0, -0.5]);
        Ok(())
    }

    #[test]
    fn all_dtypes_round_trip() -> Result<(), TensorError> {
        assert_eq!(
            Tensor::from_f64([3u64], &[1.5, f64::MAX, -0.0])?.to_f64_vec()?,
            vec![1.5, f64::MAX, -0.0]
        );
        assert_eq!(
            Tensor::from_u8([2u64], &[0, 255])?.to_u8_vec()?,
            vec![0, 255]
        );
        assert_eq!(
            Tensor::from_i32([2u64], &[i32::MIN, 7])?.to_i32_vec()?,
            vec![i32::MIN, 7]
        );
        assert_eq!(Tensor::from_i64([1u64], &[-9])?.to_i64_vec()?, vec![-9]);
        assert_eq!(
            Tensor::from_u64([1u64], &[u64::MAX])?.to_u64_vec()?,
            vec![u64::MAX]
        );
        Ok(())
    }

    #[test]
    fn scalar_and_empty_shapes() -> Result<(), TensorError> {
        let scalar = Tensor::from_f32(Vec::new(), &[4.0])?;
        assert_eq!(scalar.num_elements()?, 1);
        assert_eq!(scalar.to_f32_vec()?, vec![4.0]);
        let empty = Tensor::from_f32(vec![3, 0, 2], &[])?;
        assert_eq!(empty.num_elements()?, 0);
        assert!(empty.data.is_empty());
        assert_eq!(empty.to_f32_vec()?, Vec::<f32>::new());
        Ok(())
    }

    #[test]
    fn bool_tensors() -> Result<(), TensorError> {
        let t = Tensor::from_bool(vec![1, 3], &[true, false, true])?;
        assert_eq!(t.dtype(), DType::DtypeUint8);
        assert_eq!(t.data, vec![1, 0, 1]);
        assert_eq!(t.to_bool_vec()?, vec![true, false, true]);

        let bad = Tensor::from_u8(vec![2, 2], &[0, 1, 1, 2])?;
        assert_eq!(
            bad.to_bool_vec(),
            Err(TensorError::InvalidBool {
                index: vec![1, 1],
                value: 2
            })
        );
        Ok(())
    }

    #[test]
    fn constructor_rejects_wrong_value_count() {
        assert_eq!(
            Tensor::from_f32(vec![2, 3], &[0.0; 5]),
            Err(TensorError::ElementCount {
                shape: vec![2, 3],
                expected: 6,
                actual: 5
            })
        );
    }

    #[test]
    fn reader_rejects_wrong_dtype() -> Result<(), TensorError> {
        let t = Tensor::from_f64(vec![1], &[1.0])?;
        let err = t.to_f32_vec().err();
        assert_eq!(
            err,
            Some(TensorError::DtypeMismatch {
                expected: DType::DtypeFloat32,
                found: DType::DtypeFloat64 as i32
            })
        );
        assert_eq!(
            err.map(|e| e.to_string()).as_deref(),
            Some("dtype is DTYPE_FLOAT64, expected DTYPE_FLOAT32")
        );
        let unspecified = Tensor {
            dtype: 0,
            shape: vec![],
            data: vec![],
        };
        assert_eq!(
            unspecified.validate(),
            Err(TensorError::InvalidDtype { found: 0 })
        );
        let unknown = Tensor {
            dtype: 99,
            shape: vec![],
            data: vec![0],
        };
        assert_eq!(
            unknown.validate().map_err(|e| e.to_string()),
            Err("invalid dtype unknown dtype value 99".to_owned())
        );
        Ok(())
    }

    #[test]
    fn reader_rejects_wrong_byte_length() -> Result<(), TensorError> {
        let mut t = Tensor::from_f32(vec![2, 2], &[0.0; 4])?;
        t.data.pop();
        let err = t.to_f32_vec().err();
        assert_eq!(
            err,
            Some(TensorError::DataLength {
                shape: vec![2, 2],
                dtype: DType::DtypeFloat32,
                expected_bytes: 16,
                actual_bytes: 15
            })
        );
        assert_eq!(t.validate().err(), err);
        t.shape = vec![u64::MAX, 2];
        assert_eq!(
            t.to_f32_vec(),
            Err(TensorError::ShapeTooLarge {
                shape: vec![u64::MAX, 2]
            })
        );
        Ok(())
    }

    #[test]
    fn finite_check_names_the_element() -> Result<(), TensorError> {
        let t = Tensor::from_f32(vec![2, 1, 3], &[0.0, 1.0, 2.0, 3.0, f32::NAN, 5.0])?;
        match t.to_f32_vec_finite() {
            Err(TensorError::NonFinite { index, value }) => {
                assert_eq!(index, vec![1, 0, 1]);
                assert!(value.is_nan());
            }
            other => panic!("expected NonFinite, got {other:?}"),
        }
        let inf = Tensor::from_f32(vec![1], &[f32::NEG_INFINITY])?;
        assert!(matches!(
            inf.to_f32_vec_finite(),
            Err(TensorError::NonFinite { .. })
        ));
        assert_eq!(
            Tensor::from_f32(vec![2], &[1.0, 2.0])?.to_f32_vec_finite()?,
            vec![1.0, 2.0]
        );
        Ok(())
    }

    #[test]
    fn check_shape() -> Result<(), TensorError> {
        let t = Tensor::from_f32(vec![2, 3, 4], &[0.0; 24])?;
        assert_eq!(t.check_shape(&[2, 3, 4]), Ok(()));
        assert_eq!(
            t.check_shape(&[2, 3, 5]).map_err(|e| e.to_string()),
            Err("shape is [2, 3, 4], expected [2, 3, 5]".to_owned())
        );
        Ok(())
    }

    #[test]
    fn item_sizes() {
        assert_eq!(DType::DtypeUnspecified.item_size(), None);
        assert_eq!(DType::DtypeUint8.item_size(), Some(1));
        assert_eq!(DType::DtypeFloat32.item_size(), Some(4));
        assert_eq!(DType::DtypeUint64.item_size(), Some(8));
    }
}
