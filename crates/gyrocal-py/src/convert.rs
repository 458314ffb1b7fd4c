//! Conversions between Python objects and the plain Rust values the core works on: numeric
//! array-likes to fixed-width point lists (with errors naming the argument), point lists to
//! NumPy arrays, and serde values to and from Python's built-in containers.

use numpy::ndarray::{Array1, Array2, ArrayD, IxDyn};
use numpy::prelude::*;
use numpy::{PyArray, PyArrayDyn, PyUntypedArray};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};

/// A `ValueError` with the given message.
pub(crate) fn value_error(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

/// `obj` for an error message: its repr when short, else its type. Never fails: an object
/// whose repr raises (a list nested too deep to print) is described by its type.
pub(crate) fn describe(obj: &Bound<'_, PyAny>) -> String {
    let kind = obj
        .get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "object".into());
    match obj.repr() {
        Ok(r) if r.to_string().chars().count() <= 80 => r.to_string(),
        _ => format!("a {kind}"),
    }
}

/// What kind of non-number `obj` is, when it is a bool, a NumPy array of more than zero
/// dimensions, or a NumPy scalar (or 0-d array) that is not a real number; None otherwise.
fn non_number(obj: &Bound<'_, PyAny>) -> PyResult<Option<String>> {
    if obj.is_exact_instance_of::<PyFloat>()
        || (obj.is_instance_of::<PyInt>() && !obj.is_instance_of::<PyBool>())
    {
        return Ok(None);
    }
    if obj.is_instance_of::<PyBool>() {
        return Ok(Some("bool".into()));
    }
    let np = obj.py().import("numpy")?;
    let array = obj.cast::<PyUntypedArray>().ok();
    if let Some(a) = &array
        && a.ndim() > 0
    {
        return Ok(Some(format!("an array of shape {}", shape_text(a.shape()))));
    }
    if array.is_some() || obj.is_instance(&np.getattr("generic")?)? {
        let dtype = obj.getattr("dtype")?;
        let kind: String = dtype.getattr("kind")?.extract()?;
        if !matches!(kind.as_str(), "f" | "i" | "u") {
            return Ok(Some(format!("NumPy {}", dtype.str()?)));
        }
    }
    Ok(None)
}

/// A number argument (`#[pyo3(from_py_with = real)]`): an int, a float or a NumPy real scalar.
/// Bools, complex numbers (whose imaginary part NumPy would silently drop), strings and arrays
/// raise TypeError; pyo3 notes the argument's name.
pub(crate) fn real(obj: &Bound<'_, PyAny>) -> PyResult<f64> {
    if let Some(kind) = non_number(obj)? {
        return Err(PyTypeError::new_err(format!(
            "must be a real number, not {kind}"
        )));
    }
    obj.extract::<f64>()
}

/// `real` for an optional argument (None stays None).
pub(crate) fn optional_real(obj: &Bound<'_, PyAny>) -> PyResult<Option<f64>> {
    if obj.is_none() {
        Ok(None)
    } else {
        real(obj).map(Some)
    }
}

/// An integer argument: ints and NumPy integer scalars; bools (which Python would take as
/// 0 or 1) and everything else raise TypeError, out-of-range values OverflowError.
fn integer<'py, T: FromPyObjectOwned<'py>>(obj: &Bound<'py, PyAny>) -> PyResult<T> {
    if let Some(kind) = non_number(obj)? {
        return Err(PyTypeError::new_err(format!(
            "must be an integer, not {kind}"
        )));
    }
    obj.extract::<T>().map_err(Into::into)
}

/// `integer` as i64 (for `#[pyo3(from_py_with = ...)]`).
pub(crate) fn int_i64(obj: &Bound<'_, PyAny>) -> PyResult<i64> {
    integer(obj)
}

/// `integer` as an optional i64 (None stays None).
pub(crate) fn optional_int_i64(obj: &Bound<'_, PyAny>) -> PyResult<Option<i64>> {
    if obj.is_none() {
        Ok(None)
    } else {
        integer(obj).map(Some)
    }
}

/// `integer` as u64.
pub(crate) fn int_u64(obj: &Bound<'_, PyAny>) -> PyResult<u64> {
    integer(obj)
}

/// `integer` as usize.
pub(crate) fn int_usize(obj: &Bound<'_, PyAny>) -> PyResult<usize> {
    integer(obj)
}

/// `integer` as u32.
pub(crate) fn int_u32(obj: &Bound<'_, PyAny>) -> PyResult<u32> {
    integer(obj)
}

/// Whether non-finite values (NaN, infinity) are accepted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Finite {
    /// Refuse NaN and infinities, naming the first offending row.
    Required,
    /// Accept them (stored results such as residuals of unprojectable points).
    Optional,
}

/// `obj` as a C-ordered array of `float64` of any shape, with errors naming `name`.
///
/// Accepts anything `numpy.asarray` accepts whose dtype is a real number (float, signed or
/// unsigned integer); booleans, complex numbers, strings and objects are refused.
fn as_float_array<'py>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<(Vec<usize>, Vec<f64>)> {
    let (shape, data) = float_data(obj, name)?;
    let data = match data {
        FloatData::Borrowed(ro) => ro.as_array().as_slice().unwrap_or(&[]).to_vec(),
        FloatData::Owned(v) => v,
    };
    Ok((shape, data))
}

/// Float64 data in C order: borrowed from a C-contiguous float64 NumPy array, else a copy.
pub(crate) enum FloatData<'py> {
    Borrowed(numpy::PyReadonlyArrayDyn<'py, f64>),
    Owned(Vec<f64>),
}

impl FloatData<'_> {
    pub(crate) fn as_slice(&self) -> &[f64] {
        match self {
            // Only made from an array in C order (`float_data`).
            FloatData::Borrowed(ro) => ro.as_array().to_slice().unwrap_or(&[]),
            FloatData::Owned(v) => v,
        }
    }
}

/// `obj` as float64 data of any shape, without a copy when it already is a C-contiguous
/// float64 array (large inputs: the triangulation's pixels); errors naming `name`.
pub(crate) fn float_data<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
) -> PyResult<(Vec<usize>, FloatData<'py>)> {
    let py = obj.py();
    let np = py.import("numpy")?;
    let arr = np
        .call_method1("asarray", (obj,))
        .map_err(|e| value_error(format!("{name} cannot be read as an array of numbers: {e}")))?;
    let arr = arr
        .cast_into::<PyUntypedArray>()
        .map_err(|_| value_error(format!("{name} cannot be read as an array of numbers")))?;
    let dtype = arr.dtype();
    if !matches!(dtype.kind(), b'f' | b'i' | b'u') {
        return Err(value_error(format!(
            "{name} must hold real numbers (float64); got an array of dtype {}",
            dtype.str()?
        )));
    }
    let arr = np
        .call_method1("asarray", (arr, np.getattr("float64")?))?
        .cast_into::<PyArrayDyn<f64>>()
        .map_err(|_| value_error(format!("{name} could not be converted to float64")))?;
    let ro = arr
        .try_readonly()
        .map_err(|e| value_error(format!("{name}: {e}")))?;
    let shape = ro.as_array().shape().to_vec();
    // In C order (NumPy's `as_slice` would also take Fortran order, in memory order).
    if ro.as_array().as_slice().is_some() {
        return Ok((shape, FloatData::Borrowed(ro)));
    }
    // Not C-contiguous: `iter` walks the logical (C) order whatever the strides (element by
    // element, several times slower than a block copy).
    let data = ro.as_array().iter().copied().collect();
    Ok((shape, FloatData::Owned(data)))
}

/// `obj` as a float64 array of any shape: `(shape, data in C order)`, errors naming `name`.
pub(crate) fn float_array(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<(Vec<usize>, Vec<f64>)> {
    as_float_array(obj, name)
}

/// A shape as NumPy prints it: `(3,)`, `(2, 4, 3)`.
pub(crate) fn shape_text(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => {
            let parts: Vec<String> = shape.iter().map(ToString::to_string).collect();
            format!("({})", parts.join(", "))
        }
    }
}

/// Points of `K` coordinates from an `(N, K)` array-like, or from a single `(K,)` point when
/// `allow_single` (the returned flag says which was given).
pub(crate) fn points<const K: usize>(
    obj: &Bound<'_, PyAny>,
    name: &str,
    allow_single: bool,
    finite: Finite,
) -> PyResult<(Vec<[f64; K]>, bool)> {
    let (shape, data) = as_float_array(obj, name)?;
    let single = match shape.as_slice() {
        // (N, 1, K) is OpenCV's layout of N points (projectPoints, findChessboardCorners).
        [_, k] | [_, 1, k] if *k == K => false,
        [k] if allow_single && *k == K => true,
        _ => {
            let want = if allow_single {
                format!("(N, {K}), (N, 1, {K}) or ({K},)")
            } else {
                format!("(N, {K}) or (N, 1, {K})")
            };
            return Err(value_error(format!(
                "{name} must have shape {want}; got shape {}{}",
                shape_text(&shape),
                reshape_hint(&shape, K)
            )));
        }
    };
    let pts: Vec<[f64; K]> = data
        .chunks_exact(K)
        .map(|c| core::array::from_fn(|j| c[j]))
        .collect();
    if finite == Finite::Required
        && let Some(i) = pts.iter().position(|p| !p.iter().all(|v| v.is_finite()))
    {
        let at = if single {
            String::new()
        } else {
            format!("[{i}]")
        };
        return Err(value_error(format!(
            "{name}{at} has a non-finite coordinate (NaN or infinity); remove or fix it"
        )));
    }
    Ok((pts, single))
}

/// How to turn an array of `shape` into `(N, k)` points, for an error message: a transpose
/// for `(k, N)`, a reshape when the size is a multiple of `k`; empty otherwise.
fn reshape_hint(shape: &[usize], k: usize) -> String {
    let size: usize = shape.iter().product();
    match shape {
        [a, n] if *a == k && *n != k => {
            format!(" (points in columns? transpose it: .T gives ({n}, {k}))")
        }
        _ if shape.len() > 1 && size > 0 && size.is_multiple_of(k) => {
            format!(
                " (reshape to (N, {k}): .reshape(-1, {k}) gives ({}, {k}))",
                size / k
            )
        }
        _ => String::new(),
    }
}

/// A world-to-camera rotation: a (3, 3) matrix, or an OpenCV rvec (a Rodrigues rotation vector,
/// radians) shaped (3,), (3, 1) or (1, 3), converted with the core's exponential map (what
/// cv2.Rodrigues does).
pub(crate) fn rotation(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<nalgebra::Matrix3<f64>> {
    let (shape, data) = as_float_array(obj, name)?;
    match shape.as_slice() {
        [3, 3] => {
            if !data.iter().all(|v| v.is_finite()) {
                return Err(value_error(format!(
                    "{name} has a non-finite entry (NaN or infinity)"
                )));
            }
            Ok(nalgebra::Matrix3::from_row_slice(&data))
        }
        [3] | [3, 1] | [1, 3] => {
            let r = nalgebra::Vector3::new(data[0], data[1], data[2]);
            if !r.norm().is_finite() {
                return Err(value_error(format!(
                    "{name} (a rotation vector, rad) must be finite with a finite norm; got {}",
                    describe(obj)
                )));
            }
            Ok(gyrocal_core::rotation::exp_so3(&r))
        }
        _ => Err(value_error(format!(
            "{name} must be a (3, 3) rotation matrix or a rotation vector (OpenCV's rvec) of \
             shape (3,), (3, 1) or (1, 3); got shape {}",
            shape_text(&shape)
        ))),
    }
}

/// A translation (or any 3-vector of a pose): (3,), or OpenCV's tvec shapes (3, 1) and (1, 3).
pub(crate) fn translation(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<[f64; 3]> {
    let (shape, data) = as_float_array(obj, name)?;
    if !matches!(shape.as_slice(), [3] | [3, 1] | [1, 3]) {
        return Err(value_error(format!(
            "{name} must have shape (3,), (3, 1) or (1, 3); got shape {}{}",
            shape_text(&shape),
            if shape.iter().product::<usize>() == 3 {
                " (reshape to (3,): .reshape(3))"
            } else {
                ""
            }
        )));
    }
    if !data.iter().all(|v| v.is_finite()) {
        return Err(value_error(format!(
            "{name} has a non-finite entry (NaN or infinity)"
        )));
    }
    Ok([data[0], data[1], data[2]])
}

/// A fixed-shape `R x C` matrix (row-major) from an array-like.
pub(crate) fn matrix<const R: usize, const C: usize>(
    obj: &Bound<'_, PyAny>,
    name: &str,
    finite: Finite,
) -> PyResult<[[f64; C]; R]> {
    let (shape, data) = as_float_array(obj, name)?;
    if shape.as_slice() != [R, C] {
        return Err(value_error(format!(
            "{name} must have shape ({R}, {C}); got shape {}",
            shape_text(&shape)
        )));
    }
    if finite == Finite::Required && !data.iter().all(|v| v.is_finite()) {
        return Err(value_error(format!(
            "{name} has a non-finite entry (NaN or infinity)"
        )));
    }
    Ok(core::array::from_fn(|i| {
        core::array::from_fn(|j| data[i * C + j])
    }))
}

/// A fixed-length vector from an array-like.
pub(crate) fn vector<const N: usize>(
    obj: &Bound<'_, PyAny>,
    name: &str,
    finite: Finite,
) -> PyResult<[f64; N]> {
    let (shape, data) = as_float_array(obj, name)?;
    if shape.as_slice() != [N] {
        return Err(value_error(format!(
            "{name} must have shape ({N},); got shape {}",
            shape_text(&shape)
        )));
    }
    if finite == Finite::Required && !data.iter().all(|v| v.is_finite()) {
        return Err(value_error(format!(
            "{name} has a non-finite entry (NaN or infinity)"
        )));
    }
    Ok(core::array::from_fn(|i| data[i]))
}

/// A vector of any length (for `dist_coeffs`): (n,), or OpenCV's (1, n) and (n, 1).
pub(crate) fn any_vector(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<f64>> {
    let (shape, data) = as_float_array(obj, name)?;
    if !matches!(shape.as_slice(), [_] | [1, _] | [_, 1]) {
        return Err(value_error(format!(
            "{name} must have shape (n,), (1, n) or (n, 1); got shape {} (flatten it: \
             .ravel())",
            shape_text(&shape)
        )));
    }
    if !data.iter().all(|v| v.is_finite()) {
        return Err(value_error(format!(
            "{name} has a non-finite entry (NaN or infinity)"
        )));
    }
    Ok(data)
}

/// `(N, K)` float64 array from points, or `(K,)` when `single`.
pub(crate) fn points_to_array<'py, const K: usize>(
    py: Python<'py>,
    pts: &[[f64; K]],
    single: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let flat: Vec<f64> = pts.iter().flatten().copied().collect();
    if single && pts.len() == 1 {
        return Ok(PyArray::from_owned_array(py, Array1::from(flat)).into_any());
    }
    let arr = Array2::from_shape_vec((pts.len(), K), flat)
        .map_err(|e| value_error(format!("internal shape error: {e}")))?;
    Ok(PyArray::from_owned_array(py, arr).into_any())
}

/// `R x C` float64 array from a row-major matrix.
pub(crate) fn matrix_to_array<'py, const R: usize, const C: usize>(
    py: Python<'py>,
    m: &[[f64; C]; R],
) -> Bound<'py, PyAny> {
    let arr = Array2::from_shape_fn((R, C), |(i, j)| m[i][j]);
    PyArray::from_owned_array(py, arr).into_any()
}

/// float64 array of the given shape from C-ordered data.
pub(crate) fn nd_array<'py>(
    py: Python<'py>,
    shape: &[usize],
    data: Vec<f64>,
) -> PyResult<Bound<'py, PyAny>> {
    let arr = ArrayD::from_shape_vec(IxDyn(shape), data)
        .map_err(|e| value_error(format!("internal shape error: {e}")))?;
    Ok(PyArray::from_owned_array(py, arr).into_any())
}

/// 1-D float64 array.
pub(crate) fn vector_to_array<'py>(py: Python<'py>, v: &[f64]) -> Bound<'py, PyAny> {
    PyArray::from_owned_array(py, Array1::from(v.to_vec())).into_any()
}

/// Deepest nesting of lists and dicts `py_to_value` reads: far beyond any camera, sensor or
/// result dict, and shallow enough that the recursion cannot overflow the stack (a list nested
/// a million deep is cheap to build in Python).
const MAX_DEPTH: usize = 64;

/// A Python value read into Rust: what every `from_dict` deserializes. Unlike JSON it holds
/// NaN and the infinities, which results may carry (an undefined Allan deviation).
#[derive(Debug, Clone)]
pub(crate) enum Value {
    Null,
    Bool(bool),
    UInt(u64),
    Int(i64),
    Float(f64),
    Str(String),
    List(Vec<Value>),
    Map(Vec<(String, Value)>),
}

/// Whether `py_to_value` accepts NaN and the infinities.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum Floats {
    /// Every float must be finite (a camera, a sensor): the error names the position.
    Finite,
    /// Any float: the reader checks the values that must be finite.
    Any,
}

/// Python object (dict, list, tuple, str, int, float, bool, None; NumPy arrays and scalars
/// via `tolist()`) to a `Value`. `path` names the position for error messages. Bools stay
/// bools, so a number field refuses `True`.
pub(crate) fn py_to_value(obj: &Bound<'_, PyAny>, path: &str, floats: Floats) -> PyResult<Value> {
    to_value(obj, path, floats, 0)
}

fn to_value(obj: &Bound<'_, PyAny>, path: &str, floats: Floats, depth: usize) -> PyResult<Value> {
    if depth > MAX_DEPTH {
        return Err(value_error(format!(
            "{path} is nested more than {MAX_DEPTH} levels deep"
        )));
    }
    if obj.is_none() {
        return Ok(Value::Null);
    }
    if let Ok(b) = obj.cast::<PyBool>() {
        return Ok(Value::Bool(b.is_true()));
    }
    if obj.cast::<PyInt>().is_ok() {
        if let Ok(u) = obj.extract::<u64>() {
            return Ok(Value::UInt(u));
        }
        if let Ok(i) = obj.extract::<i64>() {
            return Ok(Value::Int(i));
        }
        return Err(value_error(format!(
            "{path}: integer {obj} is out of range"
        )));
    }
    if let Ok(f) = obj.cast::<PyFloat>() {
        let v = f.value();
        if floats == Floats::Finite && !v.is_finite() {
            return Err(value_error(format!("{path} is {v}; it must be finite")));
        }
        return Ok(Value::Float(v));
    }
    if let Ok(s) = obj.cast::<PyString>() {
        return Ok(Value::Str(s.to_cow()?.into_owned()));
    }
    if let Ok(d) = obj.cast::<PyDict>() {
        let mut map = Vec::with_capacity(d.len());
        for (k, v) in d.iter() {
            let key: String = k.extract().map_err(|_| {
                value_error(format!(
                    "{path}: dictionary keys must be strings; got the key {}",
                    k.repr().map(|r| r.to_string()).unwrap_or_default()
                ))
            })?;
            let value = to_value(&v, &format!("{path}['{key}']"), floats, depth + 1)?;
            map.push((key, value));
        }
        return Ok(Value::Map(map));
    }
    if obj.cast::<PyList>().is_ok() || obj.cast::<PyTuple>().is_ok() {
        let mut items = Vec::new();
        for (i, item) in obj.try_iter()?.enumerate() {
            items.push(to_value(
                &item?,
                &format!("{path}[{i}]"),
                floats,
                depth + 1,
            )?);
        }
        return Ok(Value::List(items));
    }
    let np = obj.py().import("numpy")?;
    if obj.is_instance(&np.getattr("ndarray")?)? || obj.is_instance(&np.getattr("generic")?)? {
        return to_value(&obj.call_method0("tolist")?, path, floats, depth);
    }
    Err(value_error(format!(
        "{path}: cannot read a value of type {}",
        obj.get_type().name()?
    )))
}

impl<'de> serde::de::IntoDeserializer<'de, serde::de::value::Error> for Value {
    type Deserializer = Value;
    fn into_deserializer(self) -> Value {
        self
    }
}

impl<'de> serde::Deserializer<'de> for Value {
    type Error = serde::de::value::Error;

    fn deserialize_any<V: serde::de::Visitor<'de>>(
        self,
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        use serde::de::value::{MapDeserializer, SeqDeserializer};
        match self {
            Value::Null => visitor.visit_unit(),
            Value::Bool(b) => visitor.visit_bool(b),
            Value::UInt(u) => visitor.visit_u64(u),
            Value::Int(i) => visitor.visit_i64(i),
            Value::Float(f) => visitor.visit_f64(f),
            Value::Str(s) => visitor.visit_string(s),
            Value::List(items) => {
                let mut seq = SeqDeserializer::new(items.into_iter());
                let out = visitor.visit_seq(&mut seq)?;
                seq.end()?;
                Ok(out)
            }
            Value::Map(entries) => {
                let mut map = MapDeserializer::new(entries.into_iter());
                let out = visitor.visit_map(&mut map)?;
                map.end()?;
                Ok(out)
            }
        }
    }

    fn deserialize_option<V: serde::de::Visitor<'de>>(
        self,
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        match self {
            Value::Null => visitor.visit_none(),
            other => visitor.visit_some(other),
        }
    }

    /// A unit variant is its name; a variant with data a dict of one entry.
    fn deserialize_enum<V: serde::de::Visitor<'de>>(
        self,
        _name: &'static str,
        _variants: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        use serde::de::IntoDeserializer;
        match self {
            Value::Str(s) => visitor.visit_enum(s.into_deserializer()),
            Value::Map(entries) if entries.len() == 1 => {
                visitor.visit_enum(serde::de::value::MapAccessDeserializer::new(
                    serde::de::value::MapDeserializer::new(entries.into_iter()),
                ))
            }
            other => other.deserialize_any(visitor),
        }
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf
        unit unit_struct newtype_struct seq tuple tuple_struct map struct identifier
        ignored_any
    }
}

/// `T` from a Python object read by `py_to_value`, with errors naming the offending entry's
/// path (`sensor.width: invalid value ...`) after `what`.
pub(crate) fn from_py<T: serde::de::DeserializeOwned>(
    obj: &Bound<'_, PyAny>,
    what: &str,
    floats: Floats,
) -> PyResult<T> {
    from_value(py_to_value(obj, what, floats)?, what)
}

/// `T` from a `Value`, with errors naming the offending entry's path after `what`.
pub(crate) fn from_value<T: serde::de::DeserializeOwned>(value: Value, what: &str) -> PyResult<T> {
    serde_path_to_error::deserialize(value).map_err(|e| {
        let mut path = e.path().to_string();
        // An unknown field's message names it already: the path is its parent's.
        if e.inner().to_string().starts_with("unknown field") {
            path = path
                .rsplit_once('.')
                .map(|(p, _)| p.to_owned())
                .unwrap_or_default();
        }
        if path.is_empty() || path == "." {
            value_error(format!("invalid {what}: {}", e.inner()))
        } else {
            value_error(format!("invalid {what}: {path}: {}", e.inner()))
        }
    })
}

/// A serde value as Python built-ins, the one conversion behind every `to_dict`: structs and
/// maps become dicts (keys in field order), sequences lists, integers `int`, floats `float`
/// (NaN kept), `None` None and unit variants their name. pythonize makes fixed-size arrays
/// tuples; the dicts have always held lists, so tuples are turned into lists.
pub(crate) fn to_py<'py, T: serde::Serialize + ?Sized>(
    py: Python<'py>,
    value: &T,
) -> PyResult<Bound<'py, PyAny>> {
    let obj = pythonize::pythonize(py, value).map_err(|e| value_error(e.to_string()))?;
    tuples_to_lists(obj)
}

/// `to_py` of a value that serializes as a struct or map.
pub(crate) fn to_py_dict<'py, T: serde::Serialize + ?Sized>(
    py: Python<'py>,
    value: &T,
) -> PyResult<Bound<'py, PyDict>> {
    Ok(to_py(py, value)?.cast_into::<PyDict>()?)
}

fn tuples_to_lists(obj: Bound<'_, PyAny>) -> PyResult<Bound<'_, PyAny>> {
    if let Ok(t) = obj.cast::<PyTuple>() {
        let items: Vec<_> = t.iter().map(tuples_to_lists).collect::<PyResult<_>>()?;
        return Ok(PyList::new(obj.py(), items)?.into_any());
    }
    if let Ok(l) = obj.cast::<PyList>() {
        for i in 0..l.len() {
            let item = l.get_item(i)?;
            if item.is_instance_of::<PyTuple>()
                || item.is_instance_of::<PyList>()
                || item.is_instance_of::<PyDict>()
            {
                l.set_item(i, tuples_to_lists(item)?)?;
            }
        }
    } else if let Ok(d) = obj.cast::<PyDict>() {
        let items: Vec<_> = d.iter().collect();
        for (k, v) in items {
            d.set_item(k, tuples_to_lists(v)?)?;
        }
    }
    Ok(obj)
}
