"""Monte-Carlo campaigns (``duallane campaign``): spec, case generation, parallel execution,
scoring and report; see docs/campaigns.md."""
