//! "Did you mean ...?": the closest known name to a misspelt one, for the messages about unknown
//! joints, options, constraints and functions. Plain Levenshtein distance on a few dozen short names
//! per message is cheap enough that no index is worth keeping.

/// The candidate closest to `name` by edit distance (case-insensitive), if it is close enough to be a
/// plausible typo.
pub fn closest<'a>(name: &str, candidates: impl Iterator<Item = &'a str>) -> Option<&'a str> {
    let lower = name.to_lowercase();
    let mut best: Option<(usize, &str)> = None;
    for c in candidates {
        let candidate = c.to_lowercase();
        // An abbreviation ("prio" for "priority") counts as one edit.
        let d = if lower.len() >= 3 && candidate.starts_with(&lower) { 1 } else { edit_distance(&lower, &candidate) };
        if best.is_none_or(|(bd, _)| d < bd) {
            best = Some((d, c));
        }
    }
    let limit = (name.chars().count() / 3).max(2);
    best.filter(|(d, _)| *d <= limit).map(|(_, c)| c)
}

/// The message tail for an unknown `name`: ` (did you mean 'x'?)` with the [`closest`] candidate, or
/// nothing when none is close.
pub fn did_you_mean<'a>(name: &str, candidates: impl Iterator<Item = &'a str>) -> String {
    closest(name, candidates).map(|s| format!(" (did you mean '{s}'?)")).unwrap_or_default()
}

fn edit_distance(a: &str, b: &str) -> usize {
    let a: Vec<char> = a.chars().collect();
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    let mut cur = vec![0; b.len() + 1];
    for (i, ca) in a.iter().enumerate() {
        cur[0] = i + 1;
        for (j, cb) in b.iter().enumerate() {
            let sub = prev[j] + usize::from(ca != cb);
            cur[j + 1] = sub.min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    prev[b.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closest_name_suggests_typos_only() {
        let names = ["l_wrist", "r_wrist", "skullbase"];
        assert_eq!(closest("lwrist", names.iter().copied()), Some("l_wrist"));
        assert_eq!(closest("L_WRIST", names.iter().copied()), Some("l_wrist"));
        assert_eq!(closest("pelvis", names.iter().copied()), None);
    }

    #[test]
    fn edit_distance_counts_edits() {
        assert_eq!(edit_distance("kitten", "sitting"), 3);
        assert_eq!(edit_distance("", "abc"), 3);
        assert_eq!(edit_distance("abc", "abc"), 0);
    }
}
