//! Between Rust and Python values: the parameters in, the command out, an exception as the
//! text Python itself would print.

use numpy::{PyArray1, PyArrayMethods as _, PyUntypedArray, PyUntypedArrayMethods as _};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyFloat, PyInt, PyList, PySequence, PyTuple};

use controller::{ControllerError, Params, toml};

/// The scenario's `[controller.params]` as a dict: tables as dicts, arrays as lists, and
/// datetimes as the strings TOML writes (Python's `datetime` cannot hold every TOML one).
pub fn params<'py>(py: Python<'py>, table: &Params) -> PyResult<Bound<'py, PyDict>> {
    let dict = PyDict::new(py);
    for (key, value) in table {
        dict.set_item(key, value_of(py, value)?)?;
    }
    Ok(dict)
}

fn value_of<'py>(py: Python<'py>, value: &toml::Value) -> PyResult<Bound<'py, PyAny>> {
    Ok(match value {
        toml::Value::String(s) => s.into_pyobject(py)?.into_any(),
        toml::Value::Integer(i) => i.into_pyobject(py)?.into_any(),
        toml::Value::Float(x) => x.into_pyobject(py)?.into_any(),
        toml::Value::Boolean(b) => b.into_pyobject(py)?.to_owned().into_any(),
        toml::Value::Datetime(d) => d.to_string().into_pyobject(py)?.into_any(),
        toml::Value::Array(items) => PyList::new(
            py,
            items
                .iter()
                .map(|v| value_of(py, v))
                .collect::<PyResult<Vec<_>>>()?,
        )?
        .into_any(),
        toml::Value::Table(t) => params(py, t)?.into_any(),
    })
}

/// `u` from what `step` returned: a sequence of exactly 2 numbers, both finite. With
/// `numpy` (loaded in this interpreter) a numpy array of shape (2,) is one too.
pub fn command(u: &Bound<'_, PyAny>, numpy: bool) -> Result<[f64; 2], ControllerError> {
    let pair = if let Ok(t) = u.cast::<PyTuple>() {
        pair_of(t.len(), |i| t.get_item(i))
    } else if let Ok(l) = u.cast::<PyList>() {
        pair_of(l.len(), |i| l.get_item(i))
    } else if numpy && let Ok(a) = u.cast::<PyUntypedArray>() {
        // Not a `collections.abc.Sequence`; a (2, 1) array has 2 items, of no numbers.
        if a.ndim() != 1 {
            None
        } else {
            let contiguous = a.cast::<PyArray1<f64>>().ok().and_then(|a| {
                let a = a.try_readonly().ok()?;
                <[f64; 2]>::try_from(a.as_slice().ok()?).ok()
            });
            contiguous.or_else(|| pair_of(a.shape()[0], |i| a.as_any().get_item(i)))
        }
    } else if let Ok(s) = u.cast::<PySequence>() {
        // A str is a sequence too, of no numbers.
        s.len().ok().and_then(|len| pair_of(len, |i| s.get_item(i)))
    } else {
        None
    };
    match pair {
        Some(u) if u.iter().all(|x| x.is_finite()) => Ok(u),
        _ => Err(ControllerError::BadCommand(one_line(&repr(u)))),
    }
}

/// The longest `repr` a bad command is named by, in characters.
const SHOWN: usize = 200;

/// `repr` on one line (a numpy array's spans several) and at most [`SHOWN`] characters.
fn one_line(repr: &str) -> String {
    let line = repr.lines().map(str::trim).collect::<Vec<_>>().join(" ");
    match line.char_indices().nth(SHOWN) {
        Some((cut, _)) => format!("{}...", &line[..cut]),
        None => line,
    }
}

/// The two numbers at `0` and `1` of a sequence of `len` items.
fn pair_of<'py>(
    len: usize,
    item: impl Fn(usize) -> PyResult<Bound<'py, PyAny>>,
) -> Option<[f64; 2]> {
    if len != 2 {
        return None;
    }
    Some([number(&item(0).ok()?)?, number(&item(1).ok()?)?])
}

/// A number as a float: a float or an int (numpy's scalars among them), or anything else
/// that converts with `float()` and is not a container (a numpy array of one element does,
/// and is a row of a wrongly shaped command).
fn number(x: &Bound<'_, PyAny>) -> Option<f64> {
    if let Ok(f) = x.cast::<PyFloat>() {
        return Some(f.value());
    }
    if x.is_instance_of::<PyInt>() {
        return x.extract().ok();
    }
    if x.hasattr(pyo3::intern!(x.py(), "__len__")).unwrap_or(true) {
        return None;
    }
    x.extract().ok()
}

/// `repr(x)`, or its type's name if even that fails.
pub fn repr(x: &Bound<'_, PyAny>) -> String {
    match x.repr() {
        Ok(r) => r.to_string(),
        Err(_) => match x.get_type().name() {
            Ok(name) => format!("<{name} object>"),
            Err(_) => "<an object without a repr>".into(),
        },
    }
}

/// `err` as Python prints an uncaught exception: the traceback and the exception's line.
pub fn traceback(py: Python<'_>, err: &PyErr) -> String {
    let formatted = || -> PyResult<String> {
        let lines = py.import("traceback")?.call_method1(
            "format_exception",
            (err.get_type(py), err.value(py), err.traceback(py)),
        )?;
        let mut text = String::new();
        for line in lines.try_iter()? {
            text.push_str(&line?.extract::<String>()?);
        }
        Ok(text)
    };
    formatted()
        .map(|t| t.trim_end().to_string())
        .unwrap_or_else(|_| err.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::ffi::CStr;

    fn eval<T>(code: &CStr, then: impl FnOnce(&Bound<'_, PyAny>) -> T) -> T {
        Python::initialize();
        Python::attach(|py| {
            let value = py.eval(code, None, None).expect("the expression evaluates");
            then(&value)
        })
    }

    /// Without numpy, which the interpreter the tests embed may not have.
    fn no_numpy(u: &Bound<'_, PyAny>) -> Result<[f64; 2], ControllerError> {
        command(u, false)
    }

    #[test]
    fn a_command_is_a_sequence_of_two_numbers() {
        assert_eq!(eval(c"(1.5, -2)", no_numpy), Ok([1.5, -2.0]));
        assert_eq!(eval(c"[0, 0.25]", no_numpy), Ok([0.0, 0.25]));
        assert_eq!(eval(c"range(3, 5)", no_numpy), Ok([3.0, 4.0]));
        assert_eq!(
            eval(c"__import__('fractions').Fraction(1, 4), 1", no_numpy),
            Ok([0.25, 1.0])
        );
    }

    #[test]
    fn anything_else_is_a_bad_command_named_by_its_repr() {
        let bad = |code: &CStr, shown: &str| {
            assert_eq!(
                eval(code, no_numpy),
                Err(ControllerError::BadCommand(shown.into())),
                "{code:?}"
            );
        };
        bad(c"[1.0]", "[1.0]");
        bad(c"(1.0, 2.0, 3.0)", "(1.0, 2.0, 3.0)");
        bad(c"None", "None");
        bad(c"1.0", "1.0");
        bad(c"'ab'", "'ab'");
        bad(c"('1', 2)", "('1', 2)");
        bad(c"([1.0], [2.0])", "([1.0], [2.0])");
        bad(c"{0: 1.0, 1: 2.0}", "{0: 1.0, 1: 2.0}");
        bad(c"(float('nan'), 0)", "(nan, 0)");
        bad(c"[float('inf'), 0]", "[inf, 0]");
        bad(
            c"(10 ** 400, 0)",
            &format!("(1{}...", "0".repeat(SHOWN - 2)),
        );
        bad(c"'a\\nb'", "'a\\nb'");
    }

    #[test]
    fn a_bad_command_is_named_on_one_line() {
        assert_eq!(
            one_line("array([[0.],\n       [0.]])"),
            "array([[0.], [0.]])"
        );
    }

    #[test]
    fn params_become_nested_python_values() {
        let table: Params = toml::from_str(
            "gain = 0.5\nsteps = 3\nname = \"ring\"\non = true\nat = 1979-05-27T07:32:00Z\n\
             list = [1, 2.5, \"x\"]\n[inner]\nk = [[1, 2], [3]]\n",
        )
        .expect("a TOML table");
        Python::initialize();
        Python::attach(|py| {
            let dict = params(py, &table).expect("the params convert");
            let globals = PyDict::new(py);
            globals.set_item("p", dict).expect("a global");
            let ok: bool = py
                .eval(
                    c"p == {'gain': 0.5, 'steps': 3, 'name': 'ring', 'on': True, \
                      'at': '1979-05-27T07:32:00Z', 'list': [1, 2.5, 'x'], \
                      'inner': {'k': [[1, 2], [3]]}} \
                      and type(p['steps']) is int and type(p['on']) is bool",
                    Some(&globals),
                    None,
                )
                .and_then(|v| v.extract())
                .expect("the comparison runs");
            assert!(
                ok,
                "{}",
                repr(globals.get_item("p").unwrap().as_ref().unwrap())
            );
        });
    }

    #[test]
    fn an_exception_reads_as_python_prints_it() {
        Python::initialize();
        Python::attach(|py| {
            let err = py
                .run(
                    c"def f():\n    raise ValueError('no gain')\nf()\n",
                    None,
                    None,
                )
                .expect_err("it raises");
            let text = traceback(py, &err);
            assert!(
                text.starts_with("Traceback (most recent call last):"),
                "{text}"
            );
            assert!(text.contains("in f"), "{text}");
            assert!(text.ends_with("ValueError: no gain"), "{text}");
        });
    }
}
