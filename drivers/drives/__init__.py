"""Motor-drive back-ends: the interface (`base`) and one module or package per protocol."""
