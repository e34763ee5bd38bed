"""The paper's tables (Markdown) and plots."""
