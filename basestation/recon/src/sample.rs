//! Detector samples and the two text forms they arrive in: a CSV with named columns, and a bare grid of counts.

use serde::{Deserialize, Serialize};

use crate::ReconError;

/// Fewest samples a reconstruction accepts.
pub const MIN_SAMPLES: usize = 16;
/// Largest side of the sampled window, in metres.
pub const MAX_WINDOW_M: f64 = 20.0;
/// Highest plausible coil height above ground, in metres.
pub const MAX_HEIGHT_M: f64 = 2.0;

/// One detector reading: coil centre `x`, `y` (metres, any planar frame), coil height
/// above ground `h` (metres) and the channel-3 value (larger = more metal; any offset);
/// where known, the elevation of the ground under the coil (`ground`, metres, any datum
/// common to the scan), which lets the kernel follow the coil's height above the object
/// rather than above the ground under the coil.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    pub x: f64,
    pub y: f64,
    pub h: f64,
    pub value: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ground: Option<f64>,
}

const COLUMNS: [&str; 4] = ["x", "y", "h", "value"];

/// Parses CSV text whose header row names `x`, `y`, `h` and `value` in any order
/// (other columns are ignored, except an optional `ground`: the ground's elevation under
/// the coil, empty where not known; blank lines and lines starting with `#` are skipped).
/// Line numbers in errors count from 1.
pub fn parse_samples_csv(text: &str) -> Result<Vec<Sample>, ReconError> {
    let (samples, _) = parse_csv(text)?;
    validate_samples(&samples)?;
    Ok(samples)
}

/// As [`parse_samples_csv`], split by an optional `coil` column (any labels; groups in
/// order of first appearance, rows kept in order). Without that column: one group.
pub fn parse_coil_samples_csv(text: &str) -> Result<Vec<Vec<Sample>>, ReconError> {
    let (samples, labels) = parse_csv(text)?;
    validate_samples(&samples)?;
    let Some(labels) = labels else {
        return Ok(vec![samples]);
    };
    let mut names: Vec<&str> = Vec::new();
    let mut groups: Vec<Vec<Sample>> = Vec::new();
    for (s, l) in samples.into_iter().zip(&labels) {
        let k = match names.iter().position(|n| n == l) {
            Some(k) => k,
            None => {
                names.push(l);
                groups.push(Vec::new());
                names.len() - 1
            }
        };
        groups[k].push(s);
    }
    Ok(groups)
}

type Parsed = (Vec<Sample>, Option<Vec<String>>);

fn parse_csv(text: &str) -> Result<Parsed, ReconError> {
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim_ascii()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    let (_, header) = lines.next().ok_or(ReconError::Empty)?;
    let names: Vec<String> = header
        .split(',')
        .map(|c| c.trim().trim_matches('"').to_ascii_lowercase())
        .collect();
    let mut index = [0usize; 4];
    for (slot, want) in index.iter_mut().zip(COLUMNS) {
        let mut found = names.iter().enumerate().filter(|(_, n)| n.as_str() == want);
        *slot = found.next().ok_or(ReconError::MissingColumn(want))?.0;
        if found.next().is_some() {
            return Err(ReconError::DuplicateColumn(want));
        }
    }
    let coil_col = names.iter().position(|n| n == "coil");
    let ground_col = names.iter().position(|n| n == "ground");
    let needed = index
        .iter()
        .chain(coil_col.iter())
        .chain(ground_col.iter())
        .max()
        .map_or(0, |m| m + 1);
    // A row's line count bounds the samples: one pass of a byte count sizes the vector.
    let mut samples = Vec::with_capacity(text.bytes().filter(|b| *b == b'\n').count() + 1);
    let mut labels = Vec::new();
    // Which of the picked fields each of the first `needed` columns fills.
    let mut slot_of = vec![usize::MAX; needed];
    // Slots 0-3: x, y, h, value; 4: coil; 5: ground.
    for (slot, col) in index.iter().enumerate() {
        slot_of[*col] = slot;
    }
    for (slot, col) in [(4, coil_col), (5, ground_col)] {
        if let Some(col) = col {
            slot_of[col] = slot;
        }
    }
    for (line, row) in lines {
        // Pick the wanted fields in one pass over the bytes, without collecting the row
        // (',' is ASCII, so every field is valid UTF-8 again).
        let mut picked: [&[u8]; 6] = [b""; 6];
        let mut found = 0usize;
        for (field, slot) in row.as_bytes().split(|b| *b == b',').zip(&slot_of) {
            found += 1;
            if let Some(p) = picked.get_mut(*slot) {
                *p = field;
            }
        }
        if found < needed {
            return Err(ReconError::ShortRow {
                line,
                expected: needed,
                found,
            });
        }
        let mut v = [0.0f64; 4];
        for ((out, field), name) in v.iter_mut().zip(&picked).zip(COLUMNS) {
            *out = match plain_decimal(field.trim_ascii()) {
                Some(x) => x,
                None => parse_number(&String::from_utf8_lossy(field), line, name)?,
            };
        }
        // An empty `ground` field: not known under this sample.
        let ground = match picked[5].trim_ascii() {
            _ if ground_col.is_none() => None,
            b"" => None,
            field => Some(match plain_decimal(field) {
                Some(x) => x,
                None => parse_number(&String::from_utf8_lossy(field), line, "ground")?,
            }),
        };
        samples.push(Sample {
            x: v[0],
            y: v[1],
            h: v[2],
            value: v[3],
            ground,
        });
        if coil_col.is_some() {
            labels.push(String::from_utf8_lossy(picked[4]).trim().to_string());
        }
    }
    Ok((samples, coil_col.map(|_| labels)))
}

/// Powers of ten that f64 holds exactly.
const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

/// Plain decimals (`-12.345`) whose digits form an integer below 2^53 and that have at
/// most 22 decimals: the digits are an exact integer and one division by an exact power
/// of ten rounds correctly, so the result equals `str::parse`. Anything else: None.
fn plain_decimal(t: &[u8]) -> Option<f64> {
    let (negative, digits) = match t.first()? {
        b'-' => (true, &t[1..]),
        b'+' => (false, &t[1..]),
        _ => (false, t),
    };
    if digits.is_empty() || digits.len() > 19 {
        return None;
    }
    let (mut mantissa, mut dot_at) = (0u64, None);
    for (k, &c) in digits.iter().enumerate() {
        let d = c.wrapping_sub(b'0');
        if d < 10 {
            mantissa = mantissa * 10 + u64::from(d);
        } else if c == b'.' && dot_at.is_none() {
            dot_at = Some(k);
        } else {
            return None;
        }
    }
    let decimals = dot_at.map_or(0, |k| digits.len() - 1 - k);
    if mantissa >= 1 << 53 || digits.len() == usize::from(dot_at.is_some()) {
        return None;
    }
    let v = mantissa as f64 / POW10.get(decimals)?;
    Some(if negative { -v } else { v })
}

fn parse_number(field: &str, line: usize, column: &str) -> Result<f64, ReconError> {
    let t = field.trim().trim_matches('"');
    if let Some(v) = plain_decimal(t.as_bytes()) {
        return Ok(v);
    }
    let v: f64 = t.parse().map_err(|_| ReconError::BadNumber {
        line,
        column: column.to_string(),
        text: t.chars().take(24).collect(),
    })?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(ReconError::NotFinite {
            line,
            column: column.to_string(),
        })
    }
}

/// Turns a bare grid of counts (rows of comma-separated numbers, no header) into samples
/// at cell centres: column `i` is `x = i * pitch_m`, row `j` is `y = j * pitch_m`, all at
/// coil height `h_m`. This is the form of the real VMP3 signature maps.
pub fn parse_grid_csv(text: &str, pitch_m: f64, h_m: f64) -> Result<Vec<Sample>, ReconError> {
    if !(pitch_m.is_finite() && pitch_m > 0.0) {
        return Err(ReconError::BadConfig(format!(
            "grid pitch {pitch_m} m is not positive"
        )));
    }
    let mut samples = Vec::new();
    let mut width = None;
    let mut row_index = 0usize;
    for (i, row) in text.lines().enumerate() {
        let row = row.trim();
        if row.is_empty() {
            continue;
        }
        let line = i + 1;
        let fields: Vec<&str> = row.split(',').collect();
        let expected = *width.get_or_insert(fields.len());
        if fields.len() != expected {
            return Err(ReconError::RaggedGrid {
                line,
                expected,
                found: fields.len(),
            });
        }
        for (col, f) in fields.iter().enumerate() {
            samples.push(Sample {
                x: col as f64 * pitch_m,
                y: row_index as f64 * pitch_m,
                h: h_m,
                value: parse_number(f, line, "cell")?,
                ground: None,
            });
        }
        row_index += 1;
    }
    validate_samples(&samples)?;
    Ok(samples)
}

/// Checks what the reconstruction relies on: enough finite samples, plausible heights, a window of sane size.
pub fn validate_samples(samples: &[Sample]) -> Result<(), ReconError> {
    validate_coils(&[samples])
}

/// As [`validate_samples`] for the samples of several coils taken together (indices in
/// errors count through the coils in order).
pub fn validate_coils(coils: &[&[Sample]]) -> Result<(), ReconError> {
    let count: usize = coils.iter().map(|c| c.len()).sum();
    if count == 0 {
        return Err(ReconError::Empty);
    }
    if count < MIN_SAMPLES {
        return Err(ReconError::TooFewSamples {
            found: count,
            needed: MIN_SAMPLES,
        });
    }
    let mut window = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for (index, s) in coils.iter().flat_map(|c| c.iter()).enumerate() {
        let ground = ("ground", s.ground.unwrap_or(0.0));
        for (what, v) in [
            ("x", s.x),
            ("y", s.y),
            ("h", s.h),
            ("value", s.value),
            ground,
        ] {
            if !v.is_finite() {
                return Err(ReconError::SampleNotFinite { index, what });
            }
        }
        if !(0.0..=MAX_HEIGHT_M).contains(&s.h) {
            return Err(ReconError::BadHeight {
                index,
                h_m: s.h,
                max_m: MAX_HEIGHT_M,
            });
        }
        window = (
            window.0.min(s.x),
            window.1.max(s.x),
            window.2.min(s.y),
            window.3.max(s.y),
        );
    }
    let (x0, x1, y0, y1) = window;
    let (width_m, height_m) = (x1 - x0, y1 - y0);
    if width_m > MAX_WINDOW_M || height_m > MAX_WINDOW_M {
        return Err(ReconError::WindowTooLarge {
            width_m,
            height_m,
            max_m: MAX_WINDOW_M,
        });
    }
    if width_m < 1e-3 || height_m < 1e-3 {
        return Err(ReconError::Degenerate { width_m, height_m });
    }
    Ok(())
}

/// Bounding box of the sample positions: (min x, max x, min y, max y).
pub fn bounds(samples: &[Sample]) -> (f64, f64, f64, f64) {
    samples.iter().fold(
        (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ),
        |(a, b, c, d), s| (a.min(s.x), b.max(s.x), c.min(s.y), d.max(s.y)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(n: usize) -> String {
        (0..n)
            .map(|i| format!("{},{},0.1,{}\n", i % 5, i / 5, i))
            .collect()
    }

    fn check(text: &str, expected: Result<usize, &str>) {
        let got = parse_samples_csv(text);
        match (got, expected) {
            (Ok(s), Ok(n)) => assert_eq!(s.len(), n, "{text}"),
            (Err(e), Err(msg)) => {
                let shown = e.to_string();
                assert!(shown.contains(msg), "`{shown}` lacks `{msg}`");
                assert!(!shown.contains('\n'), "multi-line message `{shown}`");
            }
            (got, want) => panic!("input {text:?}: got {got:?}, want {want:?}"),
        }
    }

    #[test]
    fn a_ground_column_is_read_where_given_and_checked() {
        let text = format!(
            "x,y,h,value,ground\n{}",
            (0..20)
                .map(|i| match i {
                    3 => format!("{},{},0.1,{i},\n", i % 5, i / 5),
                    _ => format!("{},{},0.1,{i},{}\n", i % 5, i / 5, 0.01 * f64::from(i)),
                })
                .collect::<String>()
        );
        let samples = parse_samples_csv(&text).expect("parses");
        assert_eq!(samples[2].ground, Some(0.02));
        assert_eq!(samples[3].ground, None, "an empty field is not known");
        // Without the column no sample knows its ground.
        let plain = parse_samples_csv(&format!("x,y,h,value\n{}", rows(20))).expect("parses");
        assert!(plain.iter().all(|s| s.ground.is_none()));
        check(
            &format!(
                "x,y,h,value,ground\n{}1,1,0.1,1,high\n",
                rows(20).replace('\n', ",0\n")
            ),
            Err("line 22: column `ground` holds `high`"),
        );
        check(
            &format!(
                "x,y,h,value,ground\n{}1,1,0.1,1,inf\n",
                rows(20).replace('\n', ",0\n")
            ),
            Err("column `ground` is not a finite"),
        );
    }

    #[test]
    fn parses_and_rejects() {
        let good = format!("x,y,h,value\n{}", rows(20));
        check(&good, Ok(20));
        let reordered = format!(
            "t, value ,h,y,x\n{}",
            (0..20)
                .map(|i| format!("{i},{i},0.1,{},{}\n", i / 5, i % 5))
                .collect::<String>()
        );
        check(&reordered, Ok(20));
        check("", Err("no samples"));
        check("x,y,value\n1,2,3\n", Err("no `h` column"));
        check("x,y,h,value,x\n", Err("twice"));
        check(&format!("x,y,h,value\n{}1,2\n", rows(20)), Err("line 22"));
        check(
            &format!("x,y,h,value\n{}1,abc,0.1,3\n", rows(20)),
            Err("line 22: column `y` holds `abc`"),
        );
        check(
            &format!("x,y,h,value\n{}1,2,0.1,NaN\n", rows(20)),
            Err("line 22: column `value` is not a finite"),
        );
        check(&format!("x,y,h,value\n{}", rows(3)), Err("only 3 samples"));
        check(
            &format!("x,y,h,value\n{}100,0,0.1,1\n", rows(20)),
            Err("more than the 20 m window"),
        );
        check(
            &format!("x,y,h,value\n{}1,1,-0.5,1\n", rows(20)),
            Err("coil height"),
        );
        check(
            &format!(
                "x,y,h,value\n{}",
                (0..20)
                    .map(|i| format!("0,{i},0.1,1\n"))
                    .collect::<String>()
            ),
            Err("no area"),
        );
    }

    #[test]
    fn plain_decimals_parse_as_std_does() {
        for t in [
            "0",
            "-0.5",
            "12.345",
            "+3.25",
            "-98482.1",
            "0.000123",
            "123456789012345",
        ] {
            assert_eq!(plain_decimal(t.as_bytes()), t.parse::<f64>().ok(), "{t}");
        }
        for t in [
            "",
            "-",
            ".",
            "1e5",
            "1.2.3",
            "nan",
            "1234567890123456789",
            "0x10",
        ] {
            assert_eq!(plain_decimal(t.as_bytes()), None, "{t}");
        }
    }

    #[test]
    fn coil_column_splits_groups() {
        let text = format!(
            "x,y,h,value,coil\n{}",
            (0..30)
                .map(|i| format!("{},{},0.1,{i},{}\n", i % 6, i / 6, i % 3))
                .collect::<String>()
        );
        let groups = parse_coil_samples_csv(&text).expect("parses");
        assert_eq!(
            groups.iter().map(Vec::len).collect::<Vec<_>>(),
            vec![10, 10, 10]
        );
        let plain = format!("x,y,h,value\n{}", rows(20));
        assert_eq!(parse_coil_samples_csv(&plain).expect("parses").len(), 1);
    }

    #[test]
    fn grid_text_becomes_cell_samples() {
        let text = (0..5).map(|r| format!("{r},1,2,3,4\n")).collect::<String>();
        let s = parse_grid_csv(&text, 0.02, 0.1).expect("valid grid");
        assert_eq!(s.len(), 25);
        assert!((s[24].x - 0.08).abs() < 1e-12 && (s[24].y - 0.08).abs() < 1e-12);
        let ragged = "1,2,3\n1,2\n";
        assert!(matches!(
            parse_grid_csv(ragged, 0.01, 0.1),
            Err(ReconError::RaggedGrid { line: 2, .. })
        ));
    }
}
