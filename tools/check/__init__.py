"""Checks of a spec before it runs: the sampled loop's stability at the hold (`stability`,
behind `tankctl check`)."""
