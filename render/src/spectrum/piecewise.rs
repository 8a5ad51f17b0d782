//! Tabulated spectra: pbrt's `PiecewiseLinearSpectrum`, inline `"spectrum"` values and `.spd`
//! files.

use std::path::{Path, PathBuf};

use super::Spectrum;

/// Everything that can be wrong with a spectrum given by the user (inline values or a file).
///
/// Scene files are user input, so every malformed table becomes one of these instead of a
/// panic; file variants carry the path and the 1-based line of the offending number.
#[derive(Debug, thiserror::Error)]
pub enum SpectrumError {
    /// The wavelength and value lists differ in length.
    #[error("spectrum has {lambdas} wavelengths but {values} values")]
    LengthMismatch {
        /// Number of wavelengths given.
        lambdas: usize,
        /// Number of values given.
        values: usize,
    },
    /// No sample at all was given.
    #[error("spectrum has no (wavelength, value) samples")]
    Empty,
    /// Inline `"spectrum"` data must be (wavelength, value) pairs.
    #[error("spectrum has {0} numbers, but it must be (wavelength, value) pairs, so an even count")]
    OddLength(usize),
    /// pbrt requires strictly increasing wavelengths.
    #[error(
        "spectrum wavelengths must increase: sample {index} is at {lambda} nm, \
         not above the previous {previous} nm"
    )]
    NotAscending {
        /// 0-based index of the offending sample (pair).
        index: usize,
        /// Wavelength of the sample before it.
        previous: f32,
        /// Its wavelength.
        lambda: f32,
    },
    /// A wavelength or value is NaN or infinite.
    #[error("spectrum sample {index} is not finite (wavelength {lambda}, value {value})")]
    NonFinite {
        /// 0-based index of the offending sample (pair).
        index: usize,
        /// Its wavelength.
        lambda: f32,
        /// Its value.
        value: f32,
    },
    /// The `.spd` file could not be read.
    #[error("{}: cannot read spectrum file: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating-system error.
        source: std::io::Error,
    },
    /// The `.spd` file holds no number.
    #[error("{}: spectrum file has no (wavelength, value) pairs", path.display())]
    EmptyFile {
        /// The file.
        path: PathBuf,
    },
    /// The `.spd` file is malformed at `line`.
    #[error("{}:{line}: {message}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong there.
        message: String,
    },
}

/// A spectrum tabulated at increasing wavelengths, linearly interpolated in between and zero
/// outside the table, exactly like pbrt-v4's `PiecewiseLinearSpectrum`.
///
/// This is what pbrt builds for inline `"spectrum"` values and for `.spd` files, so keeping
/// the same out-of-range rule (zero, not clamped) keeps our RGB projections equal to pbrt's.
#[derive(Clone, Debug, PartialEq)]
pub struct PiecewiseLinear {
    lambdas: Vec<f32>,
    values: Vec<f32>,
}

impl PiecewiseLinear {
    /// Builds a table from separate wavelength (nm) and value lists, checking what pbrt checks:
    /// equal lengths, at least one sample, strictly increasing wavelengths; also that every
    /// number is finite (NaN would break the ordering and poison every integral).
    pub fn new(lambdas: Vec<f32>, values: Vec<f32>) -> Result<Self, SpectrumError> {
        if lambdas.len() != values.len() {
            return Err(SpectrumError::LengthMismatch {
                lambdas: lambdas.len(),
                values: values.len(),
            });
        }
        if lambdas.is_empty() {
            return Err(SpectrumError::Empty);
        }
        for (index, (&lambda, &value)) in lambdas.iter().zip(&values).enumerate() {
            if !lambda.is_finite() || !value.is_finite() {
                return Err(SpectrumError::NonFinite {
                    index,
                    lambda,
                    value,
                });
            }
            if index > 0 && lambda <= lambdas[index - 1] {
                return Err(SpectrumError::NotAscending {
                    index,
                    previous: lambdas[index - 1],
                    lambda,
                });
            }
        }
        Ok(Self { lambdas, values })
    }

    /// Builds a table from pbrt's inline form `"spectrum reflectance" [ 400 0.5 500 0.6 ... ]`:
    /// alternating wavelength (nm) and value. An odd count is an error.
    pub fn from_interleaved(pairs: &[f32]) -> Result<Self, SpectrumError> {
        if !pairs.len().is_multiple_of(2) {
            return Err(SpectrumError::OddLength(pairs.len()));
        }
        let lambdas = pairs.iter().step_by(2).copied().collect();
        let values = pairs.iter().skip(1).step_by(2).copied().collect();
        Self::new(lambdas, values)
    }

    /// Value at `lambda` nm: linear interpolation between the two neighbouring samples, zero
    /// outside `[first, last]` wavelength (and for NaN).
    pub fn eval(&self, lambda: f32) -> f32 {
        interpolate(&self.lambdas, &self.values, lambda)
    }

    /// The sample wavelengths in nm, strictly increasing.
    pub fn lambdas(&self) -> &[f32] {
        &self.lambdas
    }

    /// The sample values, one per wavelength.
    pub fn values(&self) -> &[f32] {
        &self.values
    }
}

impl Spectrum for PiecewiseLinear {
    fn eval(&self, lambda: f32) -> f32 {
        PiecewiseLinear::eval(self, lambda)
    }
}

/// pbrt's piecewise-linear rule on borrowed tables (shared with the static named spectra).
/// `lambdas` must be non-empty, strictly increasing and as long as `values`.
pub(super) fn interpolate(lambdas: &[f32], values: &[f32], lambda: f32) -> f32 {
    let (Some(&first), Some(&last)) = (lambdas.first(), lambdas.last()) else {
        return 0.0;
    };
    // The negated form also sends NaN to zero.
    if !(lambda >= first && lambda <= last) {
        return 0.0;
    }
    // Number of samples at or below `lambda`; at least 1 here.
    let i = lambdas.partition_point(|&l| l <= lambda);
    if i >= lambdas.len() {
        return values[lambdas.len() - 1];
    }
    let (l0, l1) = (lambdas[i - 1], lambdas[i]);
    let t = (lambda - l0) / (l1 - l0);
    values[i - 1] + t * (values[i] - values[i - 1])
}

/// Reads a pbrt `.spd` file: whitespace-separated `wavelength value` pairs, `#` comments to
/// the end of the line. Errors name the file and the line of the problem.
pub fn read_spd_file(path: &Path) -> Result<PiecewiseLinear, SpectrumError> {
    let text = std::fs::read_to_string(path).map_err(|source| SpectrumError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_spd_text(&text, path)
}

/// Parses the text of a `.spd` file already in memory; `path` is only used in error messages.
///
/// Exists for callers that hold the bytes already (archives, network workers) and for tests.
pub fn parse_spd_text(text: &str, path: &Path) -> Result<PiecewiseLinear, SpectrumError> {
    let parse_error = |line: usize, message: String| SpectrumError::Parse {
        path: path.to_path_buf(),
        line,
        message,
    };

    // (number, 1-based line) for every number in the file.
    let mut numbers: Vec<(f32, usize)> = Vec::new();
    for (line_index, raw_line) in text.lines().enumerate() {
        let line = line_index + 1;
        let content = raw_line.split('#').next().unwrap_or("");
        for token in content.split_whitespace() {
            let value: f32 = token
                .parse()
                .map_err(|_| parse_error(line, format!("'{token}' is not a number")))?;
            if !value.is_finite() {
                return Err(parse_error(
                    line,
                    format!("'{token}' is not a finite number"),
                ));
            }
            numbers.push((value, line));
        }
    }

    if numbers.is_empty() {
        return Err(SpectrumError::EmptyFile {
            path: path.to_path_buf(),
        });
    }
    if !numbers.len().is_multiple_of(2) {
        let (lambda, line) = numbers[numbers.len() - 1];
        return Err(parse_error(
            line,
            format!(
                "wavelength {lambda} nm has no value (the file holds {} numbers, \
                 an odd count; it must be wavelength/value pairs)",
                numbers.len()
            ),
        ));
    }

    let mut lambdas = Vec::with_capacity(numbers.len() / 2);
    let mut values = Vec::with_capacity(numbers.len() / 2);
    for pair in numbers.chunks_exact(2) {
        let ((lambda, line), (value, _)) = (pair[0], pair[1]);
        if let Some(&previous) = lambdas.last()
            && lambda <= previous
        {
            return Err(parse_error(
                line,
                format!(
                    "wavelengths must increase, but {lambda} nm follows {previous} nm \
                     (entry {})",
                    lambdas.len()
                ),
            ));
        }
        lambdas.push(lambda);
        values.push(value);
    }
    // Everything `new` checks was checked above with line numbers; this cannot fail, but
    // report it rather than unwrap if it ever did.
    PiecewiseLinear::new(lambdas, values)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spd_err(text: &str) -> SpectrumError {
        parse_spd_text(text, Path::new("test.spd")).unwrap_err()
    }

    fn line_of(e: &SpectrumError) -> usize {
        match e {
            SpectrumError::Parse { line, .. } => *line,
            other => panic!("expected a parse error, got {other:?}"),
        }
    }

    #[test]
    fn interpolates_linearly_and_is_zero_outside() {
        let s = PiecewiseLinear::new(vec![400.0, 500.0, 600.0], vec![0.5, 1.0, 0.0]).unwrap();
        assert_eq!(s.eval(400.0), 0.5);
        assert_eq!(s.eval(450.0), 0.75);
        assert_eq!(s.eval(500.0), 1.0);
        assert!((s.eval(575.0) - 0.25).abs() < 1e-6);
        assert_eq!(s.eval(600.0), 0.0);
        assert_eq!(s.eval(399.99), 0.0);
        assert_eq!(s.eval(600.01), 0.0);
        assert_eq!(s.eval(f32::NAN), 0.0);
        // Through the trait as well.
        assert_eq!(Spectrum::eval(&s, 450.0), 0.75);
        assert_eq!(s.lambdas(), &[400.0, 500.0, 600.0]);
        assert_eq!(s.values(), &[0.5, 1.0, 0.0]);
    }

    #[test]
    fn single_sample_is_a_spike() {
        let s = PiecewiseLinear::new(vec![500.0], vec![2.0]).unwrap();
        assert_eq!(s.eval(500.0), 2.0);
        assert_eq!(s.eval(500.5), 0.0);
        assert_eq!(s.eval(499.5), 0.0);
    }

    #[test]
    fn new_rejects_bad_tables() {
        assert!(matches!(
            PiecewiseLinear::new(vec![400.0, 500.0], vec![1.0]),
            Err(SpectrumError::LengthMismatch {
                lambdas: 2,
                values: 1
            })
        ));
        assert!(matches!(
            PiecewiseLinear::new(vec![], vec![]),
            Err(SpectrumError::Empty)
        ));
        assert!(matches!(
            PiecewiseLinear::new(vec![400.0, 400.0], vec![1.0, 2.0]),
            Err(SpectrumError::NotAscending { index: 1, .. })
        ));
        assert!(matches!(
            PiecewiseLinear::new(vec![500.0, 400.0], vec![1.0, 2.0]),
            Err(SpectrumError::NotAscending { index: 1, .. })
        ));
        assert!(matches!(
            PiecewiseLinear::new(vec![400.0, f32::NAN], vec![1.0, 2.0]),
            Err(SpectrumError::NonFinite { index: 1, .. })
        ));
        assert!(matches!(
            PiecewiseLinear::new(vec![400.0], vec![f32::INFINITY]),
            Err(SpectrumError::NonFinite { index: 0, .. })
        ));
    }

    #[test]
    fn interleaved_pairs() {
        let s = PiecewiseLinear::from_interleaved(&[400.0, 0.5, 500.0, 0.6]).unwrap();
        assert_eq!(s.lambdas(), &[400.0, 500.0]);
        assert_eq!(s.values(), &[0.5, 0.6]);
        let e = PiecewiseLinear::from_interleaved(&[400.0, 0.5, 500.0]).unwrap_err();
        assert!(matches!(e, SpectrumError::OddLength(3)));
        assert!(e.to_string().contains("3 numbers"), "{e}");
        assert!(matches!(
            PiecewiseLinear::from_interleaved(&[]),
            Err(SpectrumError::Empty)
        ));
        assert!(matches!(
            PiecewiseLinear::from_interleaved(&[500.0, 1.0, 450.0, 1.0]),
            Err(SpectrumError::NotAscending { index: 1, .. })
        ));
    }

    #[test]
    fn spd_text_with_comments_and_blank_lines() {
        let text = "# gold\n\n400 1.5 # first\n  500\t2.5\n600 3.5\n";
        let s = parse_spd_text(text, Path::new("x.spd")).unwrap();
        assert_eq!(s.lambdas(), &[400.0, 500.0, 600.0]);
        assert_eq!(s.values(), &[1.5, 2.5, 3.5]);
        // Pairs may also span lines, as pbrt reads a flat list of numbers.
        let s = parse_spd_text("400\n1\n500 2", Path::new("x.spd")).unwrap();
        assert_eq!(s.values(), &[1.0, 2.0]);
    }

    #[test]
    fn spd_errors_name_file_and_line() {
        let e = spd_err("400 1\n500 x2\n");
        assert_eq!(line_of(&e), 2);
        let msg = e.to_string();
        assert!(msg.starts_with("test.spd:2: "), "{msg}");
        assert!(msg.contains("'x2'"), "{msg}");

        let e = spd_err("400 1\n# c\n500 2\n550\n");
        assert_eq!(line_of(&e), 4);
        assert!(e.to_string().contains("550 nm has no value"), "{e}");

        let e = spd_err("400 1\n500 2\n450 3\n");
        assert_eq!(line_of(&e), 3);
        assert!(e.to_string().contains("450 nm follows 500 nm"), "{e}");

        let e = spd_err("400 1\n500 inf\n");
        assert_eq!(line_of(&e), 2);

        let e = spd_err("# nothing here\n\n");
        assert!(matches!(e, SpectrumError::EmptyFile { .. }));
        assert!(e.to_string().starts_with("test.spd: "), "{e}");
    }

    #[test]
    fn missing_file_is_an_io_error_naming_it() {
        let e = read_spd_file(Path::new("/nonexistent/dir/Au.eta.spd")).unwrap_err();
        assert!(matches!(e, SpectrumError::Io { .. }));
        assert!(e.to_string().contains("/nonexistent/dir/Au.eta.spd"), "{e}");
    }
}
