//! Words of the messages and reports: counts with the noun in the right number.

/// `n` and the noun, singular for 1 (`count(1, "frame", "frames")` is "1 frame").
pub fn count(n: usize, one: &str, many: &str) -> String {
    format!("{n} {}", if n == 1 { one } else { many })
}

#[cfg(test)]
mod tests {
    use super::count;

    #[test]
    fn one_is_singular_and_every_other_count_plural() {
        assert_eq!(count(1, "frame", "frames"), "1 frame");
        assert_eq!(count(0, "frame", "frames"), "0 frames");
        assert_eq!(count(2, "star", "stars"), "2 stars");
    }
}
