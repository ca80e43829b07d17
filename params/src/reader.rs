//! Typed, checked access to a flat parameter map. Every name asked for is
//! remembered, so that names nobody asked for can be refused as unknown,
//! with a "did you mean" hint.

use std::cell::RefCell;
use std::collections::BTreeSet;

use crate::error::{did_you_mean, ParamError};
use crate::rosparams::{ParamMap, ParamValue};

pub struct Reader<'a> {
    map: &'a ParamMap,
    known: RefCell<BTreeSet<String>>,
}

fn err(name: &str, msg: String) -> ParamError {
    ParamError::new(name, msg)
}

impl<'a> Reader<'a> {
    pub fn new(map: &'a ParamMap) -> Reader<'a> {
        Reader {
            map,
            known: RefCell::new(BTreeSet::new()),
        }
    }

    fn get(&self, name: &str) -> Option<&'a ParamValue> {
        self.known.borrow_mut().insert(name.to_string());
        self.map.get(name)
    }

    /// Marks a name as known without reading it (parameters the scenario
    /// accepts but other layers use).
    pub fn allow(&self, name: &str) {
        self.known.borrow_mut().insert(name.to_string());
    }

    pub fn has(&self, name: &str) -> bool {
        self.get(name).is_some()
    }

    /// Names present in the map under `prefix.` (e.g. the fault names).
    pub fn children(&self, prefix: &str) -> Vec<String> {
        let p = format!("{prefix}.");
        let out: BTreeSet<String> = self
            .map
            .keys()
            .filter_map(|k| k.strip_prefix(&p))
            .map(|rest| rest.split('.').next().unwrap_or(rest).to_string())
            .collect();
        out.into_iter().collect()
    }

    fn finite(name: &str, x: f64) -> Result<f64, ParamError> {
        if x.is_finite() {
            Ok(x)
        } else {
            Err(err(
                name,
                format!("value {x} is not finite; expected a finite number"),
            ))
        }
    }

    pub fn f64_opt(&self, name: &str) -> Result<Option<f64>, ParamError> {
        match self.get(name) {
            None => Ok(None),
            Some(ParamValue::Double(d)) => Self::finite(name, *d).map(Some),
            Some(ParamValue::Integer(i)) => Ok(Some(*i as f64)),
            Some(v) => Err(err(
                name,
                format!("value {v} is a {}; expected a number", v.type_name()),
            )),
        }
    }

    pub fn f64(&self, name: &str, default: f64) -> Result<f64, ParamError> {
        Ok(self.f64_opt(name)?.unwrap_or(default))
    }

    pub fn f64_req(&self, name: &str) -> Result<f64, ParamError> {
        self.f64_opt(name)?
            .ok_or_else(|| err(name, "is missing; expected a number".to_string()))
    }

    /// A number in `[lo, hi]`.
    pub fn f64_in(&self, name: &str, default: f64, lo: f64, hi: f64) -> Result<f64, ParamError> {
        let v = self.f64(name, default)?;
        if v < lo || v > hi {
            return Err(err(name, format!("value {v} is outside [{lo}, {hi}]")));
        }
        Ok(v)
    }

    /// A probability: a number in `[0, 1]`.
    pub fn prob(&self, name: &str, default: f64) -> Result<f64, ParamError> {
        let v = self.f64(name, default)?;
        if !(0.0..=1.0).contains(&v) {
            return Err(err(
                name,
                format!("value {v} is not a probability; expected a number in [0, 1]"),
            ));
        }
        Ok(v)
    }

    pub fn i64_opt(&self, name: &str) -> Result<Option<i64>, ParamError> {
        match self.get(name) {
            None => Ok(None),
            Some(ParamValue::Integer(i)) => Ok(Some(*i)),
            Some(ParamValue::Double(d)) if d.fract() == 0.0 && d.abs() < 9.0e15 => {
                Ok(Some(*d as i64))
            }
            Some(v) => Err(err(
                name,
                format!("value {v} is a {}; expected an integer", v.type_name()),
            )),
        }
    }

    /// A non-negative integer, at least `min`.
    pub fn usize_min(
        &self,
        name: &str,
        default: Option<usize>,
        min: usize,
    ) -> Result<usize, ParamError> {
        let v = match self.i64_opt(name)? {
            Some(v) => v,
            None => match default {
                Some(d) => return Ok(d),
                None => {
                    return Err(err(
                        name,
                        format!("is missing; expected an integer >= {min}"),
                    ))
                }
            },
        };
        if v < min as i64 {
            return Err(err(
                name,
                format!("value {v} is too small; expected an integer >= {min}"),
            ));
        }
        Ok(v as usize)
    }

    pub fn bool(&self, name: &str, default: bool) -> Result<bool, ParamError> {
        match self.get(name) {
            None => Ok(default),
            Some(ParamValue::Bool(b)) => Ok(*b),
            Some(v) => Err(err(
                name,
                format!("value {v} is a {}; expected true or false", v.type_name()),
            )),
        }
    }

    pub fn string_opt(&self, name: &str) -> Result<Option<&'a str>, ParamError> {
        match self.get(name) {
            None => Ok(None),
            Some(ParamValue::String(s)) => Ok(Some(s.as_str())),
            Some(v) => Err(err(
                name,
                format!("value {v} is a {}; expected a string", v.type_name()),
            )),
        }
    }

    /// One of a fixed set of words.
    pub fn choice<'c>(
        &self,
        name: &str,
        default: &'c str,
        options: &[&'c str],
    ) -> Result<&'c str, ParamError> {
        let s = self.string_opt(name)?.unwrap_or(default);
        options.iter().copied().find(|o| *o == s).ok_or_else(|| {
            let hint = did_you_mean(s, options.iter().copied())
                .map(|h| format!(" (did you mean '{h}'?)"))
                .unwrap_or_default();
            err(
                name,
                format!("value '{s}' is not one of {}{hint}", options.join(", ")),
            )
        })
    }

    /// A flat array of numbers; `expect` gives the length required and how
    /// it was derived (for the error message).
    pub fn f64_array_opt(
        &self,
        name: &str,
        expect: Option<(usize, &str)>,
    ) -> Result<Option<Vec<f64>>, ParamError> {
        let v: Vec<f64> = match self.get(name) {
            None => return Ok(None),
            Some(ParamValue::DoubleArray(v)) => v.clone(),
            Some(ParamValue::IntegerArray(v)) => v.iter().map(|&i| i as f64).collect(),
            Some(ParamValue::Double(d)) => vec![*d],
            Some(ParamValue::Integer(i)) => vec![*i as f64],
            Some(v) => {
                return Err(err(
                    name,
                    format!(
                        "value {v} is a {}; expected an array of numbers",
                        v.type_name()
                    ),
                ))
            }
        };
        for (i, x) in v.iter().enumerate() {
            if !x.is_finite() {
                return Err(err(
                    name,
                    format!("element {i} is {x}; expected finite numbers"),
                ));
            }
        }
        if let Some((len, why)) = expect {
            if v.len() != len {
                return Err(err(
                    name,
                    format!("has {} values; expected {len} ({why})", v.len()),
                ));
            }
        }
        Ok(Some(v))
    }

    pub fn f64_array(&self, name: &str, expect: (usize, &str)) -> Result<Vec<f64>, ParamError> {
        self.f64_array_opt(name, Some(expect))?.ok_or_else(|| {
            err(
                name,
                format!(
                    "is missing; expected an array of {} numbers ({})",
                    expect.0, expect.1
                ),
            )
        })
    }

    /// Every name asked for so far.
    pub fn known_names(&self) -> BTreeSet<String> {
        self.known.borrow().clone()
    }

    /// Refuses every parameter in the map that nobody asked for.
    pub fn finish(&self) -> Result<(), ParamError> {
        let known = self.known.borrow();
        for name in self.map.keys() {
            if !known.contains(name) {
                let hint = did_you_mean(name, known.iter().map(|s| s.as_str()))
                    .map(|h| format!("; did you mean '{h}'?"))
                    .unwrap_or_default();
                return Err(err(name, format!("is not a known parameter{hint}")));
            }
        }
        Ok(())
    }
}
