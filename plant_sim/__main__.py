"""``python -m snpid.plant_sim``: run the emulated youBot base (see ``snpid.plant_sim.node``)."""

from snpid.plant_sim.node import main

if __name__ == "__main__":
    raise SystemExit(main())
