"""The chapter's analysis of stored data and the self-contained HTML report."""
