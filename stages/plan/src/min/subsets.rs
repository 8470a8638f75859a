//! Subsets of a pool, smallest sizes first, in lexicographic order.

/// The subsets of `pool` of size `k`, in lexicographic order, calling `f` until it says stop.
pub(super) fn for_each_subset(pool: &[u32], k: usize, mut f: impl FnMut(&[u32]) -> bool) {
    if k > pool.len() {
        return;
    }
    let mut idx: Vec<usize> = (0..k).collect();
    let mut cur: Vec<u32> = Vec::with_capacity(k);
    loop {
        cur.clear();
        cur.extend(idx.iter().map(|&i| pool[i]));
        if !f(&cur) {
            return;
        }
        // Next combination.
        let mut i = k;
        loop {
            if i == 0 {
                return;
            }
            i -= 1;
            if idx[i] != i + pool.len() - k {
                break;
            }
            if i == 0 {
                return;
            }
        }
        idx[i] += 1;
        for j in i + 1..k {
            idx[j] = idx[j - 1] + 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subsets_in_lexicographic_order() {
        let mut seen = Vec::new();
        for_each_subset(&[1, 2, 3, 4], 2, |s| {
            seen.push(s.to_vec());
            true
        });
        assert_eq!(
            seen,
            vec![
                vec![1, 2],
                vec![1, 3],
                vec![1, 4],
                vec![2, 3],
                vec![2, 4],
                vec![3, 4]
            ]
        );
        let mut n = 0;
        for_each_subset(&[1, 2, 3], 3, |_| {
            n += 1;
            true
        });
        assert_eq!(n, 1);
        for_each_subset(&[1, 2], 3, |_| panic!("no subsets of 3 from 2"));
        let mut stop = 0;
        for_each_subset(&[1, 2, 3, 4], 1, |_| {
            stop += 1;
            stop < 2
        });
        assert_eq!(stop, 2);
    }
}
