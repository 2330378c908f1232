// Section "Lift and the printed table": the lift of eqs. (26)-(29) and the paper's Z*_1 -> R*_1.
#import "../blocks.typ": data-figure, data-table, findings, paper-eq

#let lift(s) = {
  let d = s.data
  findings(s.findings)
  [
    Section II-B of the paper represents the convex hull of $S O(n)$ as the linear image of a
    spectrahedron (Saunderson, Parrilo and Willsky; Chen et al.). With
    $sigma_0 = mat(1, 0; 0, 1)$, $sigma_1 = mat(1, 0; 0, -1)$, $sigma_2 = mat(0, -1; 1, 0)$,
    $ P_e = 1/2 vec(1, 1) times.o sigma_0^(times.o (n-1))
      + 1/2 vec(1, -1) times.o sigma_1^(times.o (n-1)), $
    $ lambda_i = sigma_1^(times.o (i-1)) times.o sigma_2 times.o sigma_0^(times.o (n-i)), quad
      rho_i = sigma_0^(times.o (i-1)) times.o sigma_2 times.o sigma_1^(times.o (n-i)), $
    the paper defines
    #paper-eq("26", $ A_(i j) = -P_e^top lambda_i rho_j P_e, quad 1 <= i, j <= n, $)
    #paper-eq("27", $ "conv"(S O(n)) = { mat(
        chevron.l A_(1 1)\, Z chevron.r, dots.c, chevron.l A_(1 n)\, Z chevron.r;
        dots.v, dots.down, dots.v;
        chevron.l A_(n 1)\, Z chevron.r, dots.c, chevron.l A_(n n)\, Z chevron.r
      ) mid(|) Z succ.eq 0, "tr" Z = 1 }, $)
    that is, with $cal(A)(Z)_(i j) = chevron.l A_(i j), Z chevron.r$,
    #paper-eq("28", $ "conv"(S O(n)) = {cal(A)(Z) mid(|) Z succ.eq 0, "tr" Z = 1}, $)
    and the adjoint of $cal(A)$ for the trace inner product is
    #paper-eq("29", $ cal(A)^dagger (Y) = sum_(i, j) A_(i j) Y_(i j). $)
    $P_e$ has $2^(n-1)$ orthonormal columns, so each $A_(i j)$ is $2^(n-1) times 2^(n-1)$
    (#d.shape for $S O(3)$), not $2^(n-2)$ as printed. For $n = 3$, $cal(A)$ is an affine
    bijection from the trace-one symmetric $4 times 4$ matrices onto $RR^(3 times 3)$ with inverse
    $L(X) = (I_4 + cal(A)^dagger (X)) slash 4$, so $X in "conv"(S O(3)) <=> L(X) succ.eq 0$: the
    membership test used below.

    Section V prints one numeric table: the optimal lift $Z_1^*$ of agent 1, the solution of
    the semidefinite program of eq. (16), and its projection $R_1^* = cal(A)(Z_1^*)$. We build
    the $A_(i j)$ exactly as printed (`trajopt.lift.basis`) and evaluate $cal(A)(Z_1^*)$ entry by
    entry. Each printed entry is rounded to four decimals, so it is off by at most
    $delta = 5 dot 10^(-5)$; if the paper's pair is consistent, then
    $ |cal(A)(Z_1^*)_(i j) - R_(1, i j)^*| <= delta (sum |A_(i j)| + 1), $
    whose largest value is #d.bound. The largest difference found is #d.max_diff, and
    #d.within of the 9 entries are within their bound.
  ]
  data-table(s.tables.printed_z1)
  data-table(s.tables.printed_table)
  data-figure(s.figures.rounding)
  data-table(s.tables.printed_checks)
  heading(level: 2)[Facts of the lift, measured]
  [Each row is measured on the matrices built as printed; the CSV file beside this PDF holds
    the values at full precision.]
  data-table(s.tables.lift_facts)
}
