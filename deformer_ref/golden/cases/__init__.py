"""One golden case file per component. The registry imports exactly the modules in FILES."""

FILES = (
    "nn",
    "attention",
    "transformer",
    "posenc",
    "heatmap",
    "rotation",
    "mano",
    "fusion",
    "losses",
    "discriminator",
    "metrics",
    "model",
    "roi",
    "backbone",
)
