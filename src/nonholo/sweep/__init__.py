"""Parameter sweeps from config files: plans (`config`), the factored kernel (`compute`),
results on disk (`store`), the chunk loop (`runner`) and where chunks run (`executors`)."""
