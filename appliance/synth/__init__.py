"""Synthetic RGB-D generator: seeded scenes, a fast numpy ray caster, a D455 depth noise model.

Public entry points (appliance.synth.generator): ``render_sample(spec)`` renders one
``SceneSpec``; ``approach_sequence(rng, carrier_type, frames)`` yields frames of a vehicle
driving towards a carrier; ``generate(out_dir, frames, seed)`` writes a BOP-layout dataset.
"""
