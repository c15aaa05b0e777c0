"""The interactive debugger: Viser controls and preview, the latest-wins re-plan worker, and the servers."""
