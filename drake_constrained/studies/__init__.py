"""What is computed from many simulations or configurations: Pareto dominance, parallel
sweeps, the front study of one scenario, index maps, the K_r stability boundary and the
reproduction report."""
