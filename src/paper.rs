//! Numbers published in the paper, printed and plotted beside kairos's own.

/// The paper's Table I (pendulum): δ, samples, Δmin, Δmax, settling.
pub const TABLE_I: [(f64, u64, f64, f64, f64); 6] = [
    (0.1, 862, 0.05, 0.1, 30.1),
    (0.3, 303, 0.1, 0.25, 29.8),
    (0.5, 182, 0.15, 0.45, 29.4),
    (0.7, 131, 0.2, 0.6, 29.2),
    (0.9, 102, 0.25, 0.75, 29.2),
    (1.0, 92, 0.3, 0.85, 29.2),
];
