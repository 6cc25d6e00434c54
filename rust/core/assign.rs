//! Scored (track, corner) candidate pairs and the one-to-one assignment by score, shared by
//! Kalman matching and forced matching.

/// A scored (track, corner) candidate pair.
#[derive(Clone, Copy, Debug)]
pub struct Pair {
    pub score: f64,
    pub track: u32,
    pub det: u32,
}

/// Best pairs first; ties by lower track, then lower corner.
pub fn pair_order(a: &Pair, b: &Pair) -> std::cmp::Ordering {
    b.score
        .total_cmp(&a.score)
        .then(a.track.cmp(&b.track))
        .then(a.det.cmp(&b.det))
}

/// Who owns what: `track[i]` = corner of track i or −1, `owner[j]` = track of corner j or −1.
#[derive(Clone, Debug, Default)]
pub struct Assignment {
    pub track: Vec<i64>,
    pub owner: Vec<i64>,
}

impl Assignment {
    /// n tracks and m corners, nothing assigned.
    pub fn reset(&mut self, n: usize, m: usize) {
        self.track.clear();
        self.track.resize(n, -1);
        self.owner.clear();
        self.owner.resize(m, -1);
    }

    /// Unmatch track i (it must hold a corner): the corner becomes free. Returns the corner.
    pub fn release(&mut self, i: usize) -> usize {
        let j = self.track[i] as usize;
        self.owner[j] = -1;
        self.track[i] = -1;
        j
    }
}

/// One-to-one assignment by score: sorts `pairs` best first, then gives each pair whose
/// track has no entry in `track_to` and whose corner has no owner in `owner` to each
/// other. Returns the number of pairs assigned. Kalman matching starts from an empty
/// assignment; forced matching writes `track_to` = its own column and keeps the owners of
/// corners already matched.
pub fn one_to_one(pairs: &mut [Pair], track_to: &mut [i64], owner: &mut [i64]) -> usize {
    pairs.sort_unstable_by(pair_order);
    let mut count = 0;
    for p in pairs.iter() {
        let (i, j) = (p.track as usize, p.det as usize);
        if track_to[i] >= 0 || owner[j] >= 0 {
            continue;
        }
        track_to[i] = j as i64;
        owner[j] = i as i64;
        count += 1;
    }
    count
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair(score: f64, track: u32, det: u32) -> Pair {
        Pair { score, track, det }
    }

    #[test]
    fn best_score_wins_and_ties_go_to_the_lower_track() {
        let mut pairs = vec![
            pair(0.9, 0, 0),
            pair(0.95, 1, 0),
            pair(0.9, 2, 1),
            pair(0.9, 0, 1),
        ];
        let mut a = Assignment::default();
        a.reset(3, 2);
        let n = one_to_one(&mut pairs, &mut a.track, &mut a.owner);
        assert_eq!(n, 2);
        assert_eq!(a.track, vec![1, 0, -1]);
        assert_eq!(a.owner, vec![1, 0]);
    }

    #[test]
    fn owned_corners_are_kept() {
        let mut pairs = vec![pair(0.99, 0, 0), pair(0.8, 0, 1)];
        let mut to = vec![-1i64];
        let mut owner = vec![5i64, -1];
        assert_eq!(one_to_one(&mut pairs, &mut to, &mut owner), 1);
        assert_eq!((to[0], owner[0], owner[1]), (1, 5, 0));
    }
}
