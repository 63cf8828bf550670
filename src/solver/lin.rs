//! A value with its gradient with respect to a few unknowns.
//!
//! The residual and its Jacobian are assembled by the same code: every
//! discrete quantity is a `Lin`, a value plus a short list of
//! (unknown index, partial derivative) pairs. Closures return plain partials;
//! the chain rule is applied here with [`Lin::grad`]. Duplicate indices are
//! allowed and summed when the Jacobian is scattered. `N` is the capacity; it
//! is sized per quantity and overflowing it is a programming error.

use rayon::prelude::*;
use std::ops::Range;

#[derive(Clone, Copy, Debug)]
pub struct Lin<const N: usize> {
    /// The value.
    pub v: f64,
    len: usize,
    idx: [u32; N],
    d: [f64; N],
}

impl<const N: usize> Lin<N> {
    /// A constant (no dependence on the unknowns).
    #[inline]
    pub fn cst(v: f64) -> Self {
        Lin {
            v,
            len: 0,
            idx: [0; N],
            d: [0.0; N],
        }
    }

    /// Makes `self` the constant `v` in place. The gradient storage is left
    /// as it is (entries past `len` are never read), so unlike `cst` this
    /// writes no arrays: large quantities are rebuilt in place with it.
    #[inline]
    pub fn reset(&mut self, v: f64) -> &mut Self {
        self.v = v;
        self.len = 0;
        self
    }

    /// An unknown itself: value `v`, derivative 1 with respect to unknown `idx`.
    #[inline]
    pub fn var(idx: usize, v: f64) -> Self {
        let mut x = Lin::cst(v);
        x.push(idx as u32, 1.0);
        x
    }

    #[inline(always)]
    fn push(&mut self, idx: u32, d: f64) {
        assert!(self.len < N, "Lin<{N}> capacity exceeded");
        self.idx[self.len] = idx;
        self.d[self.len] = d;
        self.len += 1;
    }

    /// self += a x (value and gradient).
    #[inline(always)]
    pub fn add<const M: usize>(&mut self, a: f64, x: &Lin<M>) -> &mut Self {
        self.v += a * x.v;
        self.grad(a, x)
    }

    /// Adds a times the gradient of x, leaving the value: the chain rule
    /// step for y = f(x, ...) with ∂f/∂x = a.
    #[inline(always)]
    pub fn grad<const M: usize>(&mut self, a: f64, x: &Lin<M>) -> &mut Self {
        if a != 0.0 {
            for k in 0..x.len {
                self.push(x.idx[k], a * x.d[k]);
            }
        }
        self
    }

    /// The product x y.
    #[inline]
    pub fn mul<const A: usize, const B: usize>(x: &Lin<A>, y: &Lin<B>) -> Self {
        let mut out = Lin::cst(x.v * y.v);
        out.grad(y.v, x).grad(x.v, y);
        out
    }

    /// self += a (x y), without forming the product: the same values and
    /// partials, rounded as `add(a, &Lin::mul(x, y))` rounds them.
    #[inline(always)]
    pub fn add_product<const A: usize, const B: usize>(
        &mut self,
        a: f64,
        x: &Lin<A>,
        y: &Lin<B>,
    ) -> &mut Self {
        self.v += a * (x.v * y.v);
        if a != 0.0 {
            if y.v != 0.0 {
                for k in 0..x.len {
                    self.push(x.idx[k], a * (y.v * x.d[k]));
                }
            }
            if x.v != 0.0 {
                for k in 0..y.len {
                    self.push(y.idx[k], a * (x.v * y.d[k]));
                }
            }
        }
        self
    }

    /// A linear combination Σ a_k x_k of same-capacity quantities.
    #[inline(always)]
    pub fn comb<const M: usize>(terms: &[(f64, &Lin<M>)]) -> Self {
        let mut out = Lin::cst(0.0);
        for (a, x) in terms {
            out.add(*a, *x);
        }
        out
    }

    /// Makes `self` the linear combination Σ a_k x_k in place (see `reset`).
    #[inline]
    pub fn set_comb<const M: usize>(&mut self, terms: &[(f64, &Lin<M>)]) {
        self.reset(0.0);
        for (a, x) in terms {
            self.add(*a, *x);
        }
    }

    /// The (index, derivative) pairs.
    pub fn terms(&self) -> impl Iterator<Item = (u32, f64)> + '_ {
        (0..self.len).map(move |k| (self.idx[k], self.d[k]))
    }
}

/// Receives Jacobian entries `J[row][col]` += value.
pub trait Sink {
    /// Whether the sink keeps the Jacobian; a residual-only assembly skips
    /// the gradients altogether.
    const JACOBIAN: bool = true;
    fn add(&mut self, row: usize, col: u32, value: f64);
}

/// A sink that discards the Jacobian (residual-only evaluation).
pub struct NoJacobian;

impl Sink for NoJacobian {
    const JACOBIAN: bool = false;
    #[inline]
    fn add(&mut self, _row: usize, _col: u32, _value: f64) {}
}

/// A sink that several threads can fill at once, each with the rows of
/// one window (disjoint, increasing ranges of unknowns).
///
/// Each window's part keeps only its own rows, so every entry receives its
/// contributions from one thread, in the order a single sink would; merged,
/// the parts hold bit-identical values whatever the windows.
pub trait WindowedSink: Sink {
    /// The sink of one window.
    type Part<'a>: Sink + Send
    where
        Self: 'a;

    /// Runs `fill(item, part)` for each window, in parallel, with `items[w]`
    /// and the part of `windows[w]`, then merges the parts into `self`
    /// (cleared before: a merged entry is 0 + its window's sum). The
    /// windows cover every row, in order.
    fn fill_windows<T, F>(&mut self, windows: &[Range<usize>], items: &mut [T], fill: F)
    where
        T: Send,
        F: for<'p> Fn(&mut T, &mut Self::Part<'p>) + Sync;

    /// The Jacobian's entries in the rows before `row`, if known: what the
    /// windows are balanced by.
    fn entries_before(&self, _row: usize) -> Option<usize> {
        None
    }
}

impl WindowedSink for NoJacobian {
    type Part<'a> = NoJacobian;

    fn fill_windows<T, F>(&mut self, windows: &[Range<usize>], items: &mut [T], fill: F)
    where
        T: Send,
        F: for<'p> Fn(&mut T, &mut NoJacobian) + Sync,
    {
        assert_eq!(windows.len(), items.len(), "one item a window");
        items
            .par_iter_mut()
            .for_each(|item| fill(item, &mut NoJacobian));
    }
}

/// Adds `a x` to residual row `row` and its gradient to the Jacobian.
#[inline(always)]
pub fn emit<const N: usize>(r: &mut [f64], sink: &mut impl Sink, row: usize, a: f64, x: &Lin<N>) {
    r[row] += a * x.v;
    for (col, d) in x.terms() {
        sink.add(row, col, a * d);
    }
}

/// Adds `a x y` to residual row `row` and its gradient (product rule) to
/// the Jacobian, without forming the product.
#[inline(always)]
pub fn emit_product<const A: usize, const B: usize>(
    r: &mut [f64],
    sink: &mut impl Sink,
    row: usize,
    a: f64,
    x: &Lin<A>,
    y: &Lin<B>,
) {
    r[row] += a * x.v * y.v;
    let (ay, ax) = (a * y.v, a * x.v);
    if ay != 0.0 {
        for (col, d) in x.terms() {
            sink.add(row, col, ay * d);
        }
    }
    if ax != 0.0 {
        for (col, d) in y.terms() {
            sink.add(row, col, ax * d);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn product_rule_and_combination() {
        let x = Lin::<4>::var(0, 2.0);
        let y = Lin::<4>::var(1, 3.0);
        let p = Lin::<8>::mul(&x, &y);
        assert_eq!(p.v, 6.0);
        let g: Vec<_> = p.terms().collect();
        assert_eq!(g, vec![(0, 3.0), (1, 2.0)]);
        let mut q = Lin::<8>::cst(1.0);
        q.add_product(0.5, &x, &y);
        let mut r = Lin::<8>::cst(1.0);
        r.add(0.5, &Lin::<8>::mul(&x, &y));
        assert_eq!(q.v, r.v);
        assert_eq!(q.terms().collect::<Vec<_>>(), r.terms().collect::<Vec<_>>());
        let c = Lin::<8>::comb(&[(2.0, &x), (-1.0, &y)]);
        assert_eq!(c.v, 1.0);
        assert_eq!(c.terms().collect::<Vec<_>>(), vec![(0, 2.0), (1, -1.0)]);
    }
}
