"""The CPA bicycle model: parameters in kernel form, the generated equations of motion, the
simulator class, linearisation, characteristic speeds and an independent second derivation."""
