//! The one error type of scenario loading: it names the parameter, the
//! value and what was expected, on one line.

use std::fmt;

#[derive(Debug, Clone, PartialEq)]
pub struct ParamError {
    /// The parameter (dotted name), section or file the error is about.
    pub param: String,
    /// What is wrong and what was expected.
    pub message: String,
}

impl ParamError {
    pub fn new(param: &str, message: String) -> ParamError {
        ParamError {
            param: param.to_string(),
            message,
        }
    }
}

impl fmt::Display for ParamError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "parameter '{}': {}", self.param, self.message)
    }
}

impl std::error::Error for ParamError {}

/// Edit distance, for "did you mean" hints.
pub fn levenshtein(a: &str, b: &str) -> usize {
    let a: Vec<char> = a.chars().collect();
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    let mut cur = vec![0; b.len() + 1];
    for i in 1..=a.len() {
        cur[0] = i;
        for j in 1..=b.len() {
            let cost = usize::from(a[i - 1] != b[j - 1]);
            cur[j] = (prev[j] + 1).min(cur[j - 1] + 1).min(prev[j - 1] + cost);
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    prev[b.len()]
}

/// The closest known name to `name`, if it is close enough to be a typo.
pub fn did_you_mean<'a>(name: &str, known: impl IntoIterator<Item = &'a str>) -> Option<&'a str> {
    let mut best: Option<(&str, usize)> = None;
    for k in known {
        let d = levenshtein(&name.to_lowercase(), &k.to_lowercase());
        if best.is_none_or(|(_, bd)| d < bd) {
            best = Some((k, d));
        }
    }
    // Also match on the last dotted component alone (`trigger.epsilon` vs `eps`).
    match best {
        Some((k, d)) if d <= (name.len().max(3) / 3).max(2) => Some(k),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distances() {
        assert_eq!(levenshtein("kitten", "sitting"), 3);
        assert_eq!(levenshtein("", "ab"), 2);
        assert_eq!(
            did_you_mean("trigger.lamda", ["trigger.lambda", "trigger.mu"]),
            Some("trigger.lambda")
        );
        assert_eq!(did_you_mean("zzzzzz", ["trigger.lambda"]), None);
    }
}
