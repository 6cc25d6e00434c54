//! The per-track columns, declared once.
//!
//! [`Store`] is a struct of arrays, one `Vec` per per-track field, index order = creation
//! order (ids ascending). The one table in `columns!` below generates the struct and every
//! operation that touches all columns: grow by a track, compact, truncate, check lengths and
//! finiteness, and serialise to / parse from flat typed columns (the Python state dict,
//! `rust/py/state.rs`). Adding a per-track field is one line in that table (its type says
//! how it is serialised and checked, its width how many cells a track has).

use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};

use crate::error::TrackError;
use crate::track::state::{Member, TrackState};

/// How many cells of a column belong to one track.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Width {
    /// One cell per track.
    One,
    /// patch_size² cells (a template patch).
    Patch,
    /// history_frames cells (the last positions, oldest first).
    History,
    /// (refine_window + 2)² cells (the refinement template; none without refinement).
    Refine,
}

/// The config-derived widths (patch_size², history_frames).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dims {
    pub patch: usize,
    pub history: usize,
    pub refine: usize,
}

impl Dims {
    /// Cells per track of a column of width `w`.
    pub fn of(self, w: Width) -> usize {
        match w {
            Width::One => 1,
            Width::Patch => self.patch,
            Width::History => self.history,
            Width::Refine => self.refine,
        }
    }
}

/// Element type of a serialised column (NumPy dtype names in [`Kind::dtype`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    F64,
    I64,
    Bool,
    U8,
}

impl Kind {
    /// The NumPy dtype name.
    pub fn dtype(self) -> &'static str {
        match self {
            Kind::F64 => "float64",
            Kind::I64 => "int64",
            Kind::Bool => "bool",
            Kind::U8 => "uint8",
        }
    }
}

/// A column's values, flat and row-major.
#[derive(Clone, Debug, PartialEq)]
pub enum Values {
    F64(Vec<f64>),
    I64(Vec<i64>),
    Bool(Vec<bool>),
    U8(Vec<u8>),
}

/// One serialised column: its name, its shape (n tracks first) and its values.
#[derive(Clone, Debug, PartialEq)]
pub struct Column {
    pub name: &'static str,
    pub shape: Vec<usize>,
    pub values: Values,
}

fn invalid(msg: String) -> TrackError {
    TrackError::InvalidInput(format!("tracker state: {msg}"))
}

fn wrong_kind(name: &str, kind: Kind) -> TrackError {
    invalid(format!("{name} must be a {} array", kind.dtype()))
}

/// A cell type of a column: how it serialises (kind, trailing shape, row-major values),
/// what a new track starts with, and whether its values are finite.
pub trait Cell: Copy {
    const KIND: Kind;
    /// The shape of one cell (`[]` for a scalar, `[4, 4]` for a matrix).
    const SHAPE: &'static [usize];
    /// The value of a freshly grown row.
    fn zero() -> Self;
    fn finite(&self) -> bool {
        true
    }
    fn write(cells: &[Self]) -> Values;
    /// Cells from values of the right length (checked by the caller).
    fn read(values: Values, name: &str) -> Result<Vec<Self>, TrackError>;
}

macro_rules! float_cell {
    ($ty:ty, [$($shape:literal),*], $zero:expr, $len:literal, |$c:ident| $flat:expr, |$s:ident| $from:expr) => {
        impl Cell for $ty {
            const KIND: Kind = Kind::F64;
            const SHAPE: &'static [usize] = &[$($shape),*];
            fn zero() -> Self {
                $zero
            }
            fn finite(&self) -> bool {
                let $c = self;
                $flat.into_iter().all(|v: f64| v.is_finite())
            }
            fn write(cells: &[Self]) -> Values {
                Values::F64(cells.iter().flat_map(|$c| $flat).collect())
            }
            fn read(values: Values, name: &str) -> Result<Vec<Self>, TrackError> {
                let Values::F64(v) = values else {
                    return Err(wrong_kind(name, Kind::F64));
                };
                Ok(v.chunks_exact($len).map(|$s| $from).collect())
            }
        }
    };
}

float_cell!(f64, [], 0.0, 1, |c| [*c], |s| s[0]);
float_cell!([f64; 2], [2], [0.0; 2], 2, |c| *c, |s| [s[0], s[1]]);
float_cell!(
    Vector3<f64>,
    [3],
    Vector3::zeros(),
    3,
    |c| [c[0], c[1], c[2]],
    |s| { Vector3::from_row_slice(s) }
);
float_cell!(
    Vector4<f64>,
    [4],
    Vector4::zeros(),
    4,
    |c| [c[0], c[1], c[2], c[3]],
    |s| { Vector4::from_row_slice(s) }
);
// matrices row-major (nalgebra stores them column-major)
float_cell!(
    Matrix3<f64>,
    [3, 3],
    Matrix3::zeros(),
    9,
    |c| (0..9).map(move |k| c[(k / 3, k % 3)]),
    |s| { Matrix3::from_row_slice(s) }
);
float_cell!(
    Matrix4<f64>,
    [4, 4],
    Matrix4::zeros(),
    16,
    |c| (0..16).map(move |k| c[(k / 4, k % 4)]),
    |s| { Matrix4::from_row_slice(s) }
);

impl Cell for i64 {
    const KIND: Kind = Kind::I64;
    const SHAPE: &'static [usize] = &[];
    fn zero() -> Self {
        0
    }
    fn write(cells: &[Self]) -> Values {
        Values::I64(cells.to_vec())
    }
    fn read(values: Values, name: &str) -> Result<Vec<Self>, TrackError> {
        match values {
            Values::I64(v) => Ok(v),
            _ => Err(wrong_kind(name, Kind::I64)),
        }
    }
}

/// Counters: int64 in the state dict, checked to fit.
impl Cell for u32 {
    const KIND: Kind = Kind::I64;
    const SHAPE: &'static [usize] = &[];
    fn zero() -> Self {
        0
    }
    fn write(cells: &[Self]) -> Values {
        Values::I64(cells.iter().map(|&c| i64::from(c)).collect())
    }
    fn read(values: Values, name: &str) -> Result<Vec<Self>, TrackError> {
        let Values::I64(v) = values else {
            return Err(wrong_kind(name, Kind::I64));
        };
        v.into_iter()
            .map(|c| {
                u32::try_from(c)
                    .map_err(|_| invalid(format!("{name} must be in [0, 2^32); got {c}")))
            })
            .collect()
    }
}

impl Cell for bool {
    const KIND: Kind = Kind::Bool;
    const SHAPE: &'static [usize] = &[];
    fn zero() -> Self {
        false
    }
    fn write(cells: &[Self]) -> Values {
        Values::Bool(cells.to_vec())
    }
    fn read(values: Values, name: &str) -> Result<Vec<Self>, TrackError> {
        match values {
            Values::Bool(v) => Ok(v),
            _ => Err(wrong_kind(name, Kind::Bool)),
        }
    }
}

/// Codes (`#[repr(u8)]` enums with `TryFrom<u8>`): uint8 in the state dict, range-checked.
macro_rules! code_cell {
    ($ty:ty, $zero:expr) => {
        impl Cell for $ty {
            const KIND: Kind = Kind::U8;
            const SHAPE: &'static [usize] = &[];
            fn zero() -> Self {
                $zero
            }
            fn write(cells: &[Self]) -> Values {
                Values::U8(cells.iter().map(|&s| s as u8).collect())
            }
            fn read(values: Values, name: &str) -> Result<Vec<Self>, TrackError> {
                let Values::U8(v) = values else {
                    return Err(wrong_kind(name, Kind::U8));
                };
                v.into_iter()
                    .map(|c| <$ty>::try_from(c).map_err(|e| invalid(format!("{name}: {e}"))))
                    .collect()
            }
        }
    };
}

code_cell!(TrackState, TrackState::New);
code_cell!(Member, Member::Unknown);

/// The shape of a column of `n` tracks: n, then the width if above one, then the cell's.
fn shape_of(n: usize, w: Width, dims: Dims, cell: &[usize]) -> Vec<usize> {
    let mut shape = vec![n];
    if w != Width::One {
        shape.push(dims.of(w));
    }
    shape.extend_from_slice(cell);
    shape
}

macro_rules! columns {
    ($( $(#[doc = $doc:expr])* $name:ident : $ty:ty = $width:ident ; )*) => {
        /// Struct-of-arrays store of every live track (the columns are declared once, in
        /// the `columns!` table of `rust/track/store.rs`).
        #[derive(Clone, Debug, Default)]
        pub struct Store {
            $( $(#[doc = $doc])* pub $name: Vec<$ty>, )*
        }

        impl Store {
            /// Every column's name, in table order.
            pub const COLUMNS: &'static [&'static str] = &[$(stringify!($name)),*];

            /// Keep the first `n` tracks.
            pub fn truncate(&mut self, n: usize, dims: Dims) {
                $( self.$name.truncate(n * dims.of(Width::$width)); )*
            }

            /// Append one track with every cell at its `Cell::zero`; returns its index.
            pub fn grow(&mut self, dims: Dims) -> usize {
                let i = self.len();
                $( self.$name.resize((i + 1) * dims.of(Width::$width), <$ty as Cell>::zero()); )*
                i
            }

            /// Copy track `from` over track `to` (compaction, `to < from`).
            pub fn move_row(&mut self, from: usize, to: usize, dims: Dims) {
                $({
                    let k = dims.of(Width::$width);
                    self.$name.copy_within(from * k..(from + 1) * k, to * k);
                })*
            }

            /// Every column holds its width × the number of ids.
            pub fn check_lengths(&self, dims: Dims) -> Result<(), TrackError> {
                let n = self.id.len();
                $(
                    let (len, k) = (self.$name.len(), dims.of(Width::$width));
                    if len != n * k {
                        return Err(invalid(format!(
                            "{} must hold {n} x {k} values ({n} tracks); got {len}",
                            stringify!($name)
                        )));
                    }
                )*
                Ok(())
            }

            /// Every float column holds only finite values.
            pub fn check_finite(&self) -> Result<(), TrackError> {
                $(
                    if !self.$name.iter().all(Cell::finite) {
                        return Err(invalid(format!(
                            "{} must contain only finite values",
                            stringify!($name)
                        )));
                    }
                )*
                Ok(())
            }

            /// Every column, flat and row-major, with its shape.
            pub fn to_columns(&self, dims: Dims) -> Vec<Column> {
                let n = self.len();
                vec![$(
                    Column {
                        name: stringify!($name),
                        shape: shape_of(n, Width::$width, dims, <$ty as Cell>::SHAPE),
                        values: <$ty as Cell>::write(&self.$name),
                    },
                )*]
            }

            /// A store of `n` tracks from `get(name, kind, shape)`, which returns exactly
            /// that many values of that kind (or an error naming the column).
            pub fn from_columns<E: From<TrackError>>(
                n: usize,
                dims: Dims,
                mut get: impl FnMut(&'static str, Kind, &[usize]) -> Result<Values, E>,
            ) -> Result<Store, E> {
                Ok(Store {
                    $($name: {
                        let shape = shape_of(n, Width::$width, dims, <$ty as Cell>::SHAPE);
                        let v = get(stringify!($name), <$ty as Cell>::KIND, &shape)?;
                        <$ty as Cell>::read(v, stringify!($name))?
                    },)*
                })
            }
        }
    };
}

columns! {
    /// Track id, unique, ascending.
    id: i64 = One;
    /// Kalman state (x, y, ẋ, ẏ).
    x: Vector4<f64> = One;
    /// Kalman covariance.
    p: Matrix4<f64> = One;
    /// Whether the filter is initialised (two observations).
    has_filter: bool = One;
    /// Last observed position.
    pos: [f64; 2] = One;
    /// patch_size² normalised template per track, contiguous.
    tmpl: f64 = Patch;
    /// patch_size² normalised template of the track's first detection (`search.rs`
    /// `REFRESH_BIRTH`).
    tmpl0: f64 = Patch;
    /// (refine_window + 2)² refinement template per track (`refine.rs`; zeros = none).
    lk: f64 = Refine;
    /// Consecutive frames observed.
    hits: u32 = One;
    /// Frames observed in all.
    seen: u32 = One;
    /// Consecutive frames unobserved.
    missed: u32 = One;
    /// history_frames positions per track, oldest first, contiguous.
    hist: [f64; 2] = History;
    /// Whether the affine structure is known.
    s_known: bool = One;
    /// Affine structure (α, β, γ).
    s: Vector3<f64> = One;
    /// Structure covariance.
    s_cov: Matrix3<f64> = One;
    /// Structure normal equations: information matrix and vector.
    info: Matrix3<f64> = One;
    ivec: Vector3<f64> = One;
    /// Frames accumulated into the structure.
    s_count: u32 = One;
    /// Σ |z − t|² / r over the frames accumulated (the structure fit's residual).
    zz: f64 = One;
    /// In the object set: basis set, forced matches, gaze.
    admitted: bool = One;
    /// Consecutive frames as a structure outlier.
    bad_run: u32 = One;
    /// Positions relative to the background's motion, oldest first.
    bhist: [f64; 2] = History;
    /// The background's displacement summed over the frames since the track was last
    /// observed, this frame's included once it is known (zero when observed).
    bsum: [f64; 2] = One;
    /// The correlation of the track's last match with its template (1 at birth; 0 in a
    /// state saved before it: no history). The direct search's threshold follows it.
    ncc: f64 = One;
    /// This frame's membership.
    member: Member = One;
    /// This frame's state of the track.
    state: TrackState = One;
    /// This frame's output position (observed, rejected match, or prediction).
    out: [f64; 2] = One;
}

impl Store {
    /// Number of tracks.
    pub fn len(&self) -> usize {
        self.id.len()
    }

    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }

    /// Forget every track's structure (a fall-back to KALMAN mode, a new initialisation).
    pub fn clear_structure(&mut self) {
        for i in 0..self.len() {
            self.s_known[i] = false;
            self.s[i] = Vector3::zeros();
            self.s_cov[i] = Matrix3::zeros();
            self.info[i] = Matrix3::zeros();
            self.ivec[i] = Vector3::zeros();
            self.s_count[i] = 0;
            self.zz[i] = 0.0;
            self.admitted[i] = false;
            self.bad_run[i] = 0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DIMS: Dims = Dims {
        patch: 9,
        history: 3,
        refine: 4,
    };

    fn store(n: usize) -> Store {
        let mut st = Store::default();
        for k in 0..n {
            let i = st.grow(DIMS);
            st.id[i] = k as i64;
            st.hist[i * 3 + 2] = [k as f64, 1.0];
            st.state[i] = TrackState::Matched;
        }
        st
    }

    #[test]
    fn grow_move_truncate_keep_columns_consistent() {
        let mut st = store(4);
        assert!(st.check_lengths(DIMS).is_ok());
        st.move_row(3, 1, DIMS);
        st.truncate(2, DIMS);
        assert!(st.check_lengths(DIMS).is_ok());
        assert_eq!(st.id, vec![0, 3]);
        assert_eq!(st.hist[5], [3.0, 1.0]);
        st.hits.pop();
        assert!(st.check_lengths(DIMS).is_err());
    }

    #[test]
    fn columns_round_trip() {
        let mut st = store(3);
        st.p[1][(0, 1)] = 2.5;
        let cols = st.to_columns(DIMS);
        assert_eq!(cols.len(), Store::COLUMNS.len());
        let p = cols.iter().find(|c| c.name == "p").map(|c| c.shape.clone());
        assert_eq!(p, Some(vec![3, 4, 4]));
        let hist = cols
            .iter()
            .find(|c| c.name == "hist")
            .map(|c| c.shape.clone());
        assert_eq!(hist, Some(vec![3, 3, 2]));
        let back = Store::from_columns::<TrackError>(3, DIMS, |name, _, _| {
            Ok(cols
                .iter()
                .find(|c| c.name == name)
                .map(|c| c.values.clone())
                .unwrap_or(Values::U8(vec![])))
        });
        let back = back.map(|s| s.to_columns(DIMS));
        assert_eq!(back, Ok(cols));
    }

    #[test]
    fn bad_values_are_rejected() {
        let st = store(2);
        let mut cols = st.to_columns(DIMS);
        for c in cols.iter_mut() {
            if c.name == "state" {
                c.values = Values::U8(vec![1, 9]);
            }
        }
        let back = Store::from_columns::<TrackError>(2, DIMS, |name, _, _| {
            Ok(cols
                .iter()
                .find(|c| c.name == name)
                .map(|c| c.values.clone())
                .unwrap_or(Values::U8(vec![])))
        });
        assert!(matches!(back, Err(TrackError::InvalidInput(_))));
        let mut st = store(2);
        st.out[1][0] = f64::NAN;
        assert!(st.check_finite().is_err());
    }
}
