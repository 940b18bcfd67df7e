"""The paper's studies, one module per study (``hclm-experiment``)."""
