"""The dashboard's panels: the board (clock, tiles or table, alarms; drawn by `dashboard.js`), the
selected drone (`drone`) and the commands in tiers (`commands`)."""
