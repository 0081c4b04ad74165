//! Access to candle tensors' CPU storage without copies: read and in-place write of a tensor's
//! values, storage identity, and the layouts of the manual (graph-free) update path.

use candle_core::{CpuStorage, DType, Layout, Shape, Storage, StorageRef, Tensor};

use crate::Result;

use super::*;

/// Calls `f` with a tensor's values as a row-major f32 slice, without a copy when the tensor is
/// a contiguous f32 CPU tensor (a copy otherwise).
pub(crate) fn with_values<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    if t.dtype() == DType::F32 && t.layout().is_contiguous() {
        let (st, l) = t.storage_and_layout();
        if let Storage::Cpu(cpu) = &*st {
            let v = cpu.as_slice::<f32>()?;
            let o = l.start_offset();
            return Ok(f(&v[o..o + t.elem_count()]));
        }
    }
    Ok(f(&to_vec(t)?))
}

/// Calls `f` with a tensor's values as a mutable row-major f32 slice, in place (no copy, no
/// allocation). The tensor must be a contiguous f32 CPU tensor; its storage is write-locked
/// during `f`, so `f` must not touch the same storage through another handle.
pub(crate) fn with_values_mut<R>(t: &Tensor, f: impl FnOnce(&mut [f32]) -> R) -> Result<R> {
    struct Op<F, R> {
        f: std::cell::Cell<Option<F>>,
        out: std::cell::Cell<Option<R>>,
        n: usize,
    }
    impl<F: FnOnce(&mut [f32]) -> R, R> candle_core::InplaceOp1 for Op<F, R> {
        fn name(&self) -> &'static str {
            "spac-values-mut"
        }
        fn cpu_fwd(&self, s: &mut CpuStorage, l: &Layout) -> candle_core::Result<()> {
            let (CpuStorage::F32(v), true) = (s, l.is_contiguous()) else {
                candle_core::bail!("in-place update needs a contiguous f32 tensor")
            };
            let o = l.start_offset();
            if let Some(f) = self.f.take() {
                self.out.set(Some(f(&mut v[o..o + self.n])));
            }
            Ok(())
        }
    }
    let op = Op {
        f: std::cell::Cell::new(Some(f)),
        out: std::cell::Cell::new(None),
        n: t.elem_count(),
    };
    t.inplace_op1(&op)?;
    op.out
        .into_inner()
        .ok_or_else(|| crate::ModelError::Internal("the in-place update needs CPU tensors".into()))
}

/// Whether two CPU tensors are views of one storage (then one cannot be read while the other
/// is written in place).
pub(crate) fn shares_storage(a: &Tensor, b: &Tensor) -> bool {
    let (sa, _) = a.storage_and_layout();
    let (sb, _) = b.storage_and_layout();
    match (&*sa, &*sb) {
        (Storage::Cpu(CpuStorage::F32(x)), Storage::Cpu(CpuStorage::F32(y))) => {
            std::ptr::eq(x.as_ptr(), y.as_ptr())
        }
        _ => false,
    }
}

pub(super) fn cpu_of<'a>(s: &'a StorageRef<'_>) -> Result<&'a CpuStorage> {
    match &**s {
        Storage::Cpu(c) => Ok(c),
        _ => Err(crate::ModelError::Internal(
            "the manual update path needs CPU tensors".into(),
        )),
    }
}

pub(super) fn into_f32(s: CpuStorage) -> Result<Vec<f32>> {
    match s {
        CpuStorage::F32(v) => Ok(v),
        _ => Err(crate::ModelError::Internal(
            "the manual update path needs f32 tensors".into(),
        )),
    }
}

pub(super) fn f32_of(s: &CpuStorage) -> &[f32] {
    match s {
        CpuStorage::F32(v) => v,
        _ => &[],
    }
}

/// Row-major `(rows, cols)` layout.
pub(super) fn dense(rows: usize, cols: usize) -> Layout {
    Layout::contiguous((rows, cols))
}

/// The transpose `(cols, rows)` of a row-major `(rows, cols)` matrix starting at `offset`.
pub(super) fn transposed(rows: usize, cols: usize, offset: usize) -> Layout {
    Layout::new(Shape::from((cols, rows)), vec![1, cols], offset)
}

/// `data` as a CPU storage for the manual path (no copy).
pub(crate) fn storage(data: Vec<f32>) -> CpuStorage {
    CpuStorage::F32(data)
}

/// A storage's values (no copy).
pub(crate) fn values(s: &CpuStorage) -> &[f32] {
    f32_of(s)
}

/// The vector inside a storage (no copy).
pub(crate) fn take_values(s: CpuStorage) -> Vec<f32> {
    match s {
        CpuStorage::F32(v) => v,
        _ => Vec::new(),
    }
}
